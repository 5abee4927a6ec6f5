"""The fleet in the air together: launch pads, the predicted separation and its resolution.

After the transit stage (``planning.transit``: each vehicle's legs pad -> pose -> pad around the
zones), this stage predicts every vehicle's position over the whole flight -- take-off, transit,
the hold at the pose, the return and the landing -- from its climb, cruise, descent and landing
speeds, and where two vehicles would come too close it changes the legs until they do not.

**Separated.** Two vehicles are separated when they are at least ``separation_h_m`` apart
horizontally OR ``separation_v_m`` vertically (fleet.toml ``[launch]``, 5 m and 3 m by default),
checked while at least one of them is airborne. The predicted minimum separation is the least
horizontal distance between two vehicles at a moment when they are within ``separation_v_m`` of
each other vertically (so it is at least ``separation_h_m`` exactly when the fleet is separated).

**Launch pads.** Each vehicle takes off from its pad: the ``pad`` of its fleet entry, else a
place on a grid of ``spacing_m`` centred on home whose rows run along ``heading_deg``, in fleet
order (one vehicle alone stands on home). Missions, the simulated fleets, the SITL instances'
homes and the picture use these pads; a vehicle's home is its pad.

**The motion model** (ArduCopter's defaults, PX4's for PX4 vehicles, fleet.toml's speeds over
both): a vertical take-off at the climb speed; each leg a straight line in 3-D, flown in the
longer of its horizontal time (cruise speed, accelerating at ``accel_mps2``) and its vertical
time (climb or descent speed); waits at waypoints (``Waypoint.hold_s``) and the hold at the pose;
the landing flies to the pad at its altitude, then descends at the descent speed down to
``land_alt_low_m`` (ArduCopter's LAND_ALT_LOW) and at the landing speed below. Every vehicle is
taken to start at the same moment (the ground station arms them together).

**Resolution** (prioritised planning: each vehicle in fleet order gets the cheapest change that
keeps it separated from those placed before it, over the whole flight): its own transit altitude
(``separation_v_m + 1`` m steps above its pose, climbing at the pad and descending at the pose:
'transit altitudes'), a wait over its pad after the take-off ('ordered departures'), a wait at
its pose before the return, so that the fleet lands in order ('ordered returns'), and every
return ends over the pad ('pad' waypoint) before the landing; cost is the
extra flight time. A change is kept only if it keeps the vehicle separated with the others up to
3 s early or late (``TIME_SLACK_S``: arming, the model's speeds). Straight legs that are already
separated stay as they are.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any, Sequence

import numpy as np

from .. import geo
from ..types import Deployment, LaunchSpec, Transit, VehicleTransit, Waypoint

AIRBORNE_M = 0.5            # above its pad by more: airborne
SAMPLE_S = 0.2              # the prediction's time step
LEVEL_STEPS = 8             # transit altitudes tried above the pose
WAIT_STEP_S = 3.0           # waits tried: multiples of this (whole seconds on ArduPilot)
WAIT_STEPS = 20
MARGIN_M = 2.0              # a candidate keeps this much more than the horizontal minimum
TIME_SLACK_S = (-3.0, -1.5, 0.0, 1.5, 3.0)   # a candidate must keep clear with this much timing error


@dataclass(frozen=True)
class Speeds:
    """What the prediction flies with (m/s; accel m/s^2)."""

    cruise_mps: float
    climb_mps: float
    descent_mps: float
    land_mps: float
    accel_mps2: float = 2.5
    land_alt_low_m: float = 10.0

    @classmethod
    def defaults(cls, autopilot: str | None) -> "Speeds":
        if autopilot == "px4":      # MPC_XY_CRUISE, MPC_Z_V_AUTO_UP/DN, MPC_LAND_SPEED, MPC_ACC_HOR
            return cls(5.0, 3.0, 1.5, 0.7, 3.0, 10.0)
        # ArduCopter: WPNAV_SPEED, WPNAV_SPEED_UP/DN, LAND_SPEED, WPNAV_ACCEL, LAND_ALT_LOW
        return cls(10.0, 2.5, 1.5, 0.5, 2.5, 10.0)

    @classmethod
    def of(cls, autopilot: str | None, launch: LaunchSpec) -> "Speeds":
        base = cls.defaults(autopilot)
        over = {k: v for k, v in (("cruise_mps", launch.cruise_mps), ("climb_mps", launch.climb_mps),
                                  ("descent_mps", launch.descent_mps), ("land_mps", launch.land_mps))
                if v is not None}
        return replace(base, **over)


# --------------------------------------------------------------------------- pads


def grid_offsets_m(n: int, spacing_m: float, heading_deg: float) -> np.ndarray:
    """(n, 2) ENU offsets of a grid of ``spacing_m`` centred on (0, 0), rows along the compass
    ``heading_deg``, filled row by row."""
    cols = max(1, math.ceil(math.sqrt(n)))
    rows = math.ceil(n / cols)
    k = np.arange(n)
    u = (k % cols - (cols - 1) / 2.0) * spacing_m          # along the row
    w = -(k // cols - (rows - 1) / 2.0) * spacing_m        # across: rows behind each other
    h = math.radians(heading_deg)
    along = np.array([math.sin(h), math.cos(h)])           # compass heading -> ENU unit vector
    across = np.array([-along[1], along[0]])
    return u[:, None] * along + w[:, None] * across


def launch_pads(deployment: Deployment, fleet: Any) -> dict[str, tuple[float, float]]:
    """Each deployed vehicle's pad in ENU metres: its fleet entry's ``pad``, else the next place
    of the launch grid around home (see the module doc)."""
    origin = deployment.origin
    home = geo.to_enu_xy(origin, [deployment.home_lat_deg], [deployment.home_lon_deg])[0]
    spec = {v.name: v for v in fleet.vehicles}
    launch = getattr(fleet, "launch", None) or LaunchSpec()
    gridded = [p.name for p in deployment.poses if getattr(spec.get(p.name), "pad_lat_deg", None) is None]
    offsets = grid_offsets_m(len(gridded), launch.spacing_m, launch.heading_deg)
    out: dict[str, tuple[float, float]] = {}
    for name, off in zip(gridded, offsets):
        out[name] = (float(home[0] + off[0]), float(home[1] + off[1]))
    for p in deployment.poses:
        v = spec.get(p.name)
        if v is not None and v.pad_lat_deg is not None:
            xy = geo.to_enu_xy(origin, [v.pad_lat_deg], [v.pad_lon_deg])[0]
            out[p.name] = (float(xy[0]), float(xy[1]))
    return out


# --------------------------------------------------------------------------- the motion model


def _leg_s(h_m: float, dz_m: float, sp: Speeds) -> float:
    if h_m <= 1e-9:
        t_h = 0.0
    elif h_m >= sp.cruise_mps ** 2 / sp.accel_mps2:        # accelerate, cruise, brake
        t_h = h_m / sp.cruise_mps + sp.cruise_mps / sp.accel_mps2
    else:
        t_h = 2.0 * math.sqrt(h_m / sp.accel_mps2)
    t_v = abs(dz_m) / (sp.climb_mps if dz_m > 0 else sp.descent_mps)
    return max(t_h, t_v)


def keyframes(vt: VehicleTransit, pose: Any, sp: Speeds, hold_s: float | None) -> np.ndarray:
    """(k, 4) rows (t s, x, y, z m above home) of the vehicle's predicted flight from its
    take-off (t = 0) to its landing (or its hold at the pose, without ``hold_s``)."""
    x, y = vt.pad_enu_m
    rows = [(0.0, x, y, 0.0)]

    def go(nx, ny, nz, wait=0.0):
        t, px, py, pz = rows[-1]
        t += _leg_s(math.hypot(nx - px, ny - py), nz - pz, sp)
        rows.append((t, nx, ny, nz))
        if wait > 0:
            rows.append((t + wait, nx, ny, nz))

    go(x, y, max(vt.alt_m, AIRBORNE_M * 2))                   # the take-off over the pad
    for w in vt.outbound:
        go(w.x_enu_m, w.y_enu_m, w.alt_m, w.hold_s)
    go(float(pose.x_enu_m), float(pose.y_enu_m), float(pose.alt_m), hold_s or 0.0)
    if hold_s is None:
        return np.asarray(rows, dtype=float)
    for w in vt.inbound:
        go(w.x_enu_m, w.y_enu_m, w.alt_m, w.hold_s)
    t, px, py, pz = rows[-1]
    go(x, y, pz)                                               # to the pad at its altitude
    t, px, py, pz = rows[-1]
    low = min(pz, sp.land_alt_low_m)
    rows.append((t + (pz - low) / sp.descent_mps, x, y, low))
    rows.append((rows[-1][0] + low / sp.land_mps, x, y, 0.0))
    return np.asarray(rows, dtype=float)


def sample(frames: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(T, 3) positions at ``times`` (before the first frame: on the pad; after the last: there)."""
    t = frames[:, 0]
    return np.stack([np.interp(times, t, frames[:, k]) for k in (1, 2, 3)], axis=1)


@dataclass(frozen=True)
class Closest:
    """The least horizontal distance between two vehicles within the vertical minimum."""

    distance_m: float
    vehicles: tuple[str, str]
    at_s: float


def min_separation(tracks: np.ndarray, names: Sequence[str], times: np.ndarray, vertical_m: float
                   ) -> Closest | None:
    """Over (n, T, 3) tracks: the closest pair (see ``Closest``), at moments when one of the two
    is airborne; None when no two are ever within ``vertical_m`` of each other in the air."""
    n = len(tracks)
    best: Closest | None = None
    for i in range(n - 1):
        other = tracks[i + 1:]
        h = np.hypot(other[..., 0] - tracks[i, :, 0], other[..., 1] - tracks[i, :, 1])
        v = np.abs(other[..., 2] - tracks[i, :, 2])
        air = (other[..., 2] > AIRBORNE_M) | (tracks[i, :, 2] > AIRBORNE_M)
        h = np.where(air & (v < vertical_m), h, np.inf)
        j, k = np.unravel_index(int(np.argmin(h)), h.shape)
        if math.isfinite(h[j, k]) and (best is None or h[j, k] < best.distance_m):
            best = Closest(float(h[j, k]), (names[i], names[i + 1 + j]), float(times[k]))
    return best


def _takeoff_only(frames: np.ndarray) -> np.ndarray:
    """The take-off of a flight (its first leg), then waiting over its pad (as long as the
    prediction looks: a vehicle placed before it must keep clear of it wherever it waits)."""
    t1, x, y, z = frames[1]
    return np.asarray([frames[0], frames[1], (t1 + 1e5, x, y, z)], dtype=float)


def _min_against(placed: np.ndarray, new: np.ndarray, vertical_m: float) -> float:
    """The least horizontal distance of ``new`` ((T, 3), or (S, T, 3) for S timings) from any of
    ``placed`` (n, T, 3) within the vertical minimum, one of the two airborne (inf: never)."""
    new = new[:, None] if new.ndim == 3 else new
    h = np.hypot(placed[..., 0] - new[..., 0], placed[..., 1] - new[..., 1])
    v = np.abs(placed[..., 2] - new[..., 2])
    air = (placed[..., 2] > AIRBORNE_M) | (new[..., 2] > AIRBORNE_M)
    h = np.where(air & (v < vertical_m), h, np.inf)
    return float(h.min()) if h.size else math.inf


# --------------------------------------------------------------------------- resolution


def _wp(origin, x, y, alt, reason, hold_s=0.0) -> Waypoint:
    """A waypoint (``origin`` None: not located yet, lat/lon NaN: a candidate's)."""
    if origin is None:
        return Waypoint(float(x), float(y), float(alt), math.nan, math.nan, reason, float(hold_s))
    lat, lon = geo.from_enu_ground(origin, np.asarray([[x, y]], dtype=float))
    return Waypoint(float(x), float(y), float(alt), float(lat[0]), float(lon[0]), reason, float(hold_s))


def _levels_and_waits(vt: VehicleTransit, pose: Any) -> tuple[float | None, float, float]:
    """(level or None, departure wait, return wait) of a variant, to make it again located."""
    level = next((w.alt_m for w in vt.outbound if w.reason == "level"), None)
    dep = sum(w.hold_s for w in vt.outbound if w.reason == "departure")
    ret = sum(w.hold_s for w in vt.inbound if w.reason == "return")
    return level, dep, ret


def variant(vt: VehicleTransit, pose: Any, origin, level_m: float | None, depart_s: float, return_s: float,
            hold_s: float | None) -> VehicleTransit:
    """The vehicle's legs with its own transit altitude ``level_m`` (None: as planned), a wait
    over its pad of ``depart_s`` and one at its pose of ``return_s`` before the return."""
    alt = vt.alt_m if level_m is None else level_m
    px, py = (float(pose.x_enu_m), float(pose.y_enu_m))
    out = [_wp(origin, *vt.pad_enu_m, alt, "departure", depart_s)] if depart_s > 0 else []
    out += [replace(w, alt_m=max(w.alt_m, alt)) for w in vt.outbound]
    if level_m is not None:
        out.append(_wp(origin, px, py, alt, "level"))
    back = [_wp(origin, px, py, alt, "return", return_s)] if (level_m is not None or return_s > 0) else []
    back += [replace(w, alt_m=max(w.alt_m, alt)) for w in vt.inbound]
    # over the pad before the landing: ArduCopter's NAV_LAND flies a 3-D line to its location
    # otherwise, descending on the way (measured: 3.7 m from a neighbour landing on its pad)
    back.append(_wp(origin, *vt.pad_enu_m, back[-1].alt_m if back else float(pose.alt_m), "pad"))
    return replace(vt, alt_m=alt, outbound=tuple(out), inbound=tuple(back), land=True)


def _candidates(base_m: float, step_m: float, ceiling_m: float | None, climb_cost_s: float):
    """(cost, level or None, depart wait) in order of extra flight time."""
    out = []
    for k in range(LEVEL_STEPS + 1):
        level = None if k == 0 else base_m + k * step_m
        if level is not None and ceiling_m is not None and level > ceiling_m + 1e-9:
            break
        for d in range(WAIT_STEPS + 1):
            out.append((k * climb_cost_s + d * WAIT_STEP_S + 1e-3 * k, level, d * WAIT_STEP_S))
    out.sort(key=lambda c: c[0])
    return out


def deconflict(deployment: Deployment, transit: Transit, launch: LaunchSpec | None = None, *,
               hold_s: float | None = None, ceiling_m: float | None = None) -> Transit:
    """The transit with the fleet separated over the whole flight (see the module doc), its
    predicted minimum separation and the record for plan.json (``Transit.separation``)."""
    launch = launch or LaunchSpec()
    poses = {p.name: p for p in deployment.poses}
    vts = [v for v in transit.vehicles if v.name in poses]
    names = [v.name for v in vts]
    speeds = {v.name: Speeds.of(poses[v.name].autopilot, launch) for v in vts}
    origin = deployment.origin
    straight = [variant(v, poses[v.name], origin, None, 0.0, 0.0, hold_s) for v in vts]

    def frames(v):
        return keyframes(v, poses[v.name], speeds[v.name], hold_s)

    def horizon(all_frames):
        return max(f[-1, 0] for f in all_frames) + (60.0 if hold_s is None else 5.0)

    def clear_of(near, f, end_s):
        """``f``'s least distance from ``near`` up to ``end_s``, the others a little early or late
        too (robust to the vehicles' timing)."""
        n_t = int(np.searchsorted(times, end_s + max(TIME_SLACK_S) + SAMPLE_S))
        tt = times[:n_t]
        return _min_against(near[:, :n_t], np.stack([sample(f, tt + sh) for sh in TIME_SLACK_S]), V)

    def tracks(all_frames, times):
        return np.stack([sample(f, times) for f in all_frames]) if all_frames else np.zeros((0, len(times), 3))

    s_frames = [frames(v) for v in straight]
    H, V = launch.separation_h_m, launch.separation_v_m
    s_times = np.arange(0.0, horizon(s_frames) if s_frames else 1.0, SAMPLE_S)
    s_close = min_separation(tracks(s_frames, s_times), names, s_times, V)
    chosen, used = list(straight), set()
    if s_close is not None and s_close.distance_m < H:
        chosen, used = [], set()
        placed: list[np.ndarray] = []
        # a vehicle not placed yet still climbs over its pad from t = 0 whatever it is given
        # later, and may wait there: its take-off and its pad's column are obstacles
        climbs = [_takeoff_only(f) for f in s_frames]
        times = np.arange(0.0, max(f[-1, 0] for f in s_frames) + 2 * WAIT_STEPS * WAIT_STEP_S + 120.0, SAMPLE_S)
        for i, v in enumerate(vts):
            pose = poses[v.name]
            sp = speeds[v.name]
            others = placed + climbs[i + 1:]
            near = tracks(others, times) if others else None
            step = V + 1.0
            base = max(v.alt_m, float(pose.alt_m))
            best = None
            for cost, level, dep in _candidates(base, step, ceiling_m, 2 * step / sp.climb_mps +
                                                2 * step / sp.descent_mps):
                ok = None
                for r in range(WAIT_STEPS + 1):
                    cand = variant(v, pose, None, level, dep, r * WAIT_STEP_S, hold_s)
                    f = frames(cand)
                    if near is None:
                        ok = cand
                        break
                    if r == 0:
                        # up to its return first: no wait at the pose mends a conflict before it
                        out_end = keyframes(cand, pose, sp, None)[-1, 0] + (hold_s or 0.0)
                        d = clear_of(near, f, out_end)
                        if d < H + MARGIN_M:
                            best = (d, cand) if best is None or d > best[0] else best
                            break
                    d = clear_of(near, f, f[-1, 0])
                    if d >= H + MARGIN_M:
                        ok = cand
                        break
                    if best is None or d > best[0]:
                        best = (d, cand)
                    if hold_s is None:
                        break               # no return to wait for
                if ok is not None:
                    best = (math.inf, ok)
                    break
            pick = variant(v, pose, origin, *_levels_and_waits(best[1], pose), hold_s)   # located
            chosen.append(pick)
            placed.append(frames(pick))
            if pick.alt_m > v.alt_m + 1e-6:
                used.add("transit altitudes")
            if any(w.reason == "departure" for w in pick.outbound):
                used.add("ordered departures")
            if any(w.reason == "return" and w.hold_s > 0 for w in pick.inbound):
                used.add("ordered returns")
    c_frames = [frames(v) for v in chosen]
    times = np.arange(0.0, horizon(c_frames) if c_frames else 1.0, SAMPLE_S)
    close = min_separation(tracks(c_frames, times), names, times, V)
    flight_s = max((f[-1, 0] for f in c_frames), default=0.0)
    straight_s = max((f[-1, 0] for f in s_frames), default=0.0)
    order = ([n for _, n in sorted((f[-1, 0], n) for f, n in zip(c_frames, names))]
             if hold_s is not None else [])
    record = {
        "minimum": {"horizontal_m": H, "vertical_m": V},
        "rule": "separated when at least horizontal_m apart horizontally or vertical_m vertically, "
                "while one of the two is airborne",
        "speeds": {n: asdict(speeds[n]) for n in names},
        "assumed_hold_s": hold_s,
        "resolution": sorted(used) or ["none: the straight legs are separated"],
        "predicted_min_separation_m": None if close is None else close.distance_m,
        "closest": None if close is None else {"vehicles": list(close.vehicles), "at_s": close.at_s},
        "straight_min_separation_m": None if s_close is None else s_close.distance_m,
        "straight_closest": None if s_close is None else {"vehicles": list(s_close.vehicles),
                                                          "at_s": s_close.at_s},
        "separated": close is None or close.distance_m >= H,
        "flight_time_s": flight_s, "straight_flight_time_s": straight_s,
        "extra_flight_time_s": flight_s - straight_s,
        "landing_order": order,
        "vehicles": {v.name: {"transit_alt_m": v.alt_m,
                              "departure_wait_s": sum(w.hold_s for w in v.outbound if w.reason == "departure"),
                              "return_wait_s": sum(w.hold_s for w in v.inbound if w.reason == "return"),
                              "flight_time_s": float(f[-1, 0])} for v, f in zip(chosen, c_frames)},
    }
    return replace(transit, vehicles=tuple(chosen) + tuple(v for v in transit.vehicles if v.name not in poses),
                   predicted_min_separation_m=None if close is None else close.distance_m, separation=record)


def predicted_tracks(deployment: Deployment, transit: Transit, launch: LaunchSpec | None = None, *,
                     hold_s: float | None = None, step_s: float = SAMPLE_S):
    """(names, times, (n, T, 3) tracks) of the plan as predicted (for tests and the bench)."""
    launch = launch or LaunchSpec()
    poses = {p.name: p for p in deployment.poses}
    vts = [v for v in transit.vehicles if v.name in poses]
    fr = [keyframes(v, poses[v.name], Speeds.of(poses[v.name].autopilot, launch), hold_s) for v in vts]
    times = np.arange(0.0, max(f[-1, 0] for f in fr) + 5.0, step_s)
    return [v.name for v in vts], times, np.stack([sample(f, times) for f in fr])


def summary_line(transit: Transit) -> str | None:
    """One line for the plan summary: the predicted minimum and the resolution used."""
    rec = transit.separation
    if not rec:
        return None
    m = rec["minimum"]
    p = rec["predicted_min_separation_m"]
    s = rec["straight_min_separation_m"]
    pred = "no two vehicles ever within the vertical minimum" if p is None else f"{p:.1f} m"
    straight = "" if s is None else f" (straight legs: {s:.1f} m)"
    warn = "" if rec["separated"] else " -- BELOW the minimum"
    return (f"separation: minimum {m['horizontal_m']:g} m horizontal or {m['vertical_m']:g} m vertical; "
            f"predicted {pred}{straight}{warn}; resolution: {', '.join(rec['resolution'])}; "
            f"flight {rec['flight_time_s']:.0f} s (+{rec['extra_flight_time_s']:.0f} s)")
