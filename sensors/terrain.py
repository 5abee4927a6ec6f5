"""Sensors over terrain: the ground in a sensor's body frame, lines of sight, rays (numpy only).

The planning layer reads the DEM; a sensor only sees a ``BodyTerrain``: the ground's height
``z(x, y)`` at body-frame points (metres, relative to the sensor's reference height: the ground
under a drone that flies above ground level, home for one that flies above home; the sensor sits
``altitude_m`` above that reference at the body origin) and the ``step_m`` over which the
height changes (the DEM's resolution). NaN heights are ground nobody knows (outside the DEM).

- ``height`` / ``normal`` (unit, from central differences over one step);
- ``visible(eye, points)``: the straight line from the eye to each point stays above the
  ground (sampled every half step; the last step before the point and a 5 cm tolerance are not
  held against it, so a point is never hidden by the ground it lies on);
- ``cast(eye, directions, max_range_m)``: each ray's first intersection with the ground
  (marched every half step horizontally, then bisected to 1 mm).

``BodyTerrain.at_pose`` builds one from an ENU height function and a pose
(``p_enu = R(heading) p_body + d``, as ``missionplan.types`` defines it).

``OnTerrain`` is a sensor model placed over terrain at one pose: the same footprint/QoS/sample
contract as ``sensors.base.SensorModel``, with the terrain-aware footprint and QoS of the model
it wraps (``footprint_on_terrain``, ``qos_on_terrain``). Its sampler draws from the QoS density
per horizontal area (targets are placed on a map), on a grid of ``SAMPLE_GRID`` x
``SAMPLE_GRID`` cells over the footprint's bounding box: a cell with probability proportional
to its centre's QoS, then a point uniform in the cell (exact up to the cell size, about a
96th of the footprint). It is what the matcher samples when the plan has a DEM.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

SAMPLE_GRID = 96
_TOL_M = 0.05


class _PoseHeight:
    """Body-frame heights from an ENU height function at a pose (picklable, unlike a lambda)."""

    def __init__(self, height_enu: Callable[[np.ndarray], np.ndarray], x_m: float, y_m: float,
                 heading_rad: float, reference_m: float):
        self.height_enu = height_enu
        self.x, self.y = float(x_m), float(y_m)
        self.c, self.s = math.cos(heading_rad), math.sin(heading_rad)
        self.reference_m = float(reference_m)

    def __call__(self, xy_body: np.ndarray) -> np.ndarray:
        b = np.asarray(xy_body, dtype=float).reshape(-1, 2)
        e = np.column_stack([self.x + self.c * b[:, 0] - self.s * b[:, 1],
                             self.y + self.s * b[:, 0] + self.c * b[:, 1]])
        return np.asarray(self.height_enu(e), dtype=float) - self.reference_m


class BodyTerrain:
    """The ground's height in a sensor's body frame (see the module doc)."""

    def __init__(self, height_m: Callable[[np.ndarray], np.ndarray], step_m: float, *, key: str = ""):
        if not (isinstance(step_m, (int, float)) and math.isfinite(step_m) and step_m > 0):
            raise ValueError(f"step_m must be a finite number > 0, got {step_m!r}")
        self._h = height_m
        self.step_m = float(step_m)
        self.key = key                   # names the placement (for sensor identity in the matcher)

    @classmethod
    def flat(cls, step_m: float = 5.0) -> "BodyTerrain":
        return cls(lambda xy: np.zeros(len(np.asarray(xy).reshape(-1, 2))), step_m, key="flat")

    @classmethod
    def at_pose(cls, height_enu: Callable[[np.ndarray], np.ndarray], step_m: float, x_m: float,
                y_m: float, heading_rad: float, reference_m: float, *, key: str = "") -> "BodyTerrain":
        """Heights under a sensor at ENU ``(x_m, y_m)`` looking along ``heading_rad``, relative to
        ``reference_m`` (m above the ENU origin: the ground under it, or 0 for home)."""
        return cls(_PoseHeight(height_enu, x_m, y_m, heading_rad, reference_m), step_m,
                   key=key or f"{x_m:.3f},{y_m:.3f},{heading_rad:.6f},{reference_m:.3f}")

    # ------------------------------------------------------------------ queries
    def height(self, xy_body_m) -> np.ndarray:
        xy = np.asarray(xy_body_m, dtype=float).reshape(-1, 2)
        if len(xy) == 0:
            return np.zeros(0)
        return np.asarray(self._h(xy), dtype=float).reshape(-1)

    def normal(self, xy_body_m) -> np.ndarray:
        """(n, 3) upward unit normals of the surface (central differences over one step)."""
        xy = np.asarray(xy_body_m, dtype=float).reshape(-1, 2)
        e = 0.5 * self.step_m
        n = len(xy)
        pts = np.concatenate([xy + (e, 0.0), xy - (e, 0.0), xy + (0.0, e), xy - (0.0, e)])
        h = self.height(pts).reshape(4, n)
        gx = (h[0] - h[1]) / (2 * e)
        gy = (h[2] - h[3]) / (2 * e)
        nv = np.column_stack([-gx, -gy, np.ones(n)])
        return nv / np.linalg.norm(nv, axis=1, keepdims=True)

    def visible(self, eye_m, points_m) -> np.ndarray:
        """(n,) the segment from ``eye_m`` (3,) to each of ``points_m`` (n, 3) clears the ground."""
        eye = np.asarray(eye_m, dtype=float).reshape(3)
        p = np.asarray(points_m, dtype=float).reshape(-1, 3)
        n = len(p)
        if n == 0:
            return np.zeros(0, dtype=bool)
        d = p - eye
        horiz = np.hypot(d[:, 0], d[:, 1])
        half = 0.5 * self.step_m
        k = int(min(max(2, math.ceil(float(horiz.max()) / half)), 4096))
        t = (np.arange(1, k + 1) / (k + 1))[None, :]                 # strictly inside (0, 1)
        # the last step before the point is its own ground: not held against it
        near_end = (1.0 - t) * horiz[:, None] < self.step_m
        q = eye[None, None, :] + t[:, :, None] * d[:, None, :]        # (n, k, 3)
        g = self.height(q[:, :, :2].reshape(-1, 2)).reshape(n, k)
        below = (q[:, :, 2] < g - _TOL_M) & ~near_end
        return ~np.any(below, axis=1)

    def cast(self, eye_m, directions, max_range_m: float) -> np.ndarray:
        """(n, 3) first ground hit of rays from ``eye_m`` along ``directions`` (n, 3), within
        ``max_range_m`` of slant range; NaN rows for rays that miss (or meet unknown ground)."""
        eye = np.asarray(eye_m, dtype=float).reshape(3)
        dirs = np.asarray(directions, dtype=float).reshape(-1, 3)
        dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        n = len(dirs)
        out = np.full((n, 3), np.nan)
        if n == 0:
            return out
        horiz = np.hypot(dirs[:, 0], dirs[:, 1])
        # parameter step so that the horizontal step is half a grid step (vertical rays: a metre)
        dt = np.where(horiz > 1e-9, 0.5 * self.step_m / np.maximum(horiz, 1e-9), 1.0)
        dt = np.minimum(dt, np.maximum(max_range_m / 8.0, 1e-3))
        steps = int(min(math.ceil(float(np.max(max_range_m / dt))) + 1, 20000))
        prev_t = np.zeros(n)
        hit_lo = np.full(n, np.nan)
        hit_hi = np.full(n, np.nan)
        todo = np.ones(n, dtype=bool)
        for s in range(1, steps + 1):
            if not todo.any():
                break
            idx = np.flatnonzero(todo)
            tt = np.minimum(s * dt[idx], max_range_m)
            q = eye + tt[:, None] * dirs[idx]
            g = self.height(q[:, :2])
            under = q[:, 2] <= g
            unknown = ~np.isfinite(g)
            if under.any():
                j = idx[under]
                hit_lo[j], hit_hi[j] = prev_t[j], tt[under]
                todo[j] = False
            if unknown.any():
                todo[idx[unknown & ~under]] = False
            done_range = tt >= max_range_m
            todo[idx[done_range & ~under]] = False
            prev_t[idx] = tt
        found = np.flatnonzero(np.isfinite(hit_hi))
        if found.size:
            lo, hi = hit_lo[found], hit_hi[found]
            d = dirs[found]
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                q = eye + mid[:, None] * d
                g = self.height(q[:, :2])
                under = q[:, 2] <= g
                hi = np.where(under, mid, hi)
                lo = np.where(under, lo, mid)
                if float(np.max(hi - lo)) < 1e-3:
                    break
            q = eye + hi[:, None] * d
            out[found, :2] = q[:, :2]
            out[found, 2] = self.height(q[:, :2])
        return out


MIN_SENSOR_AGL_M = 2.0


def terrain_under_pose(ground: Any, x_m: float, y_m: float, heading_rad: float, altitude_m: float,
                       reference: str = "ground", *, min_agl_m: float = MIN_SENSOR_AGL_M
                       ) -> BodyTerrain | None:
    """The ``BodyTerrain`` of a sensor at ENU ``(x_m, y_m)`` over ``ground`` (anything with
    ``height_m(xy_enu) -> (n,)`` and ``resolution_m``), flying ``altitude_m`` above the ground
    under it (``reference`` "ground") or above home ("home"); None where the pose is not
    admissible: unknown ground under it, or the sensor less than ``min_agl_m`` above the ground."""
    if reference not in ("ground", "home"):
        raise ValueError(f"reference must be 'ground' or 'home', got {reference!r}")
    g0 = float(np.asarray(ground.height_m(np.array([[x_m, y_m]], dtype=float))).reshape(-1)[0])
    if not math.isfinite(g0):
        return None
    ref = g0 if reference == "ground" else 0.0
    if altitude_m + ref - g0 < min_agl_m:
        return None
    return BodyTerrain.at_pose(ground.height_m, float(ground.resolution_m), x_m, y_m, heading_rad, ref)


class OnTerrain:
    """A sensor model placed over terrain (see the module doc); duck-types ``SensorModel``."""

    def __init__(self, sensor: Any, terrain: BodyTerrain):
        self.sensor = sensor
        self.terrain = terrain
        self.kind = sensor.kind
        self.altitude_m = sensor.altitude_m
        self.gimbal_pitch_deg = sensor.gimbal_pitch_deg
        self._poly: np.ndarray | None = None
        self._grid = None

    @property
    def notes(self) -> tuple[str, ...]:
        return tuple(self.sensor.notes) + ("footprint and QoS on the terrain under the pose",)

    def footprint_body_m(self) -> np.ndarray:
        if self._poly is None:
            self._poly = self.sensor.footprint_on_terrain(self.terrain)
        return self._poly.copy()

    @property
    def area_m2(self) -> float:
        from .base import signed_area

        return abs(signed_area(self.footprint_body_m()))

    def qos(self, points_body_m) -> np.ndarray:
        return self.sensor.qos_on_terrain(points_body_m, self.terrain)

    def contains(self, points_body_m) -> np.ndarray:
        return self.sensor.contains_on_terrain(points_body_m, self.terrain)

    def describe(self) -> dict[str, Any]:
        d = dict(self.sensor.describe())
        d["terrain"] = self.terrain.key
        return d

    def _cells(self):
        if self._grid is None:
            poly = self.footprint_body_m()
            lo, hi = poly.min(axis=0), poly.max(axis=0)
            span = np.maximum(hi - lo, 1e-6)
            cell = span / SAMPLE_GRID
            gx = lo[0] + cell[0] * (np.arange(SAMPLE_GRID) + 0.5)
            gy = lo[1] + cell[1] * (np.arange(SAMPLE_GRID) + 0.5)
            mx, my = np.meshgrid(gx, gy, indexing="ij")
            centres = np.column_stack([mx.ravel(), my.ravel()])
            w = np.clip(self.qos(centres), 0.0, None)
            total = float(w.sum())
            if not total > 0:
                raise RuntimeError(f"{type(self.sensor).__name__} over terrain: it sees no ground "
                                   "at this pose")
            self._grid = (centres, cell, np.cumsum(w) / total)
        return self._grid

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, 2) draws from the QoS density over the terrain footprint (horizontal area)."""
        n = int(n)
        if n == 0:
            return np.empty((0, 2))
        centres, cell, cum = self._cells()
        u = rng.random((n, 3))
        k = np.minimum(cum.searchsorted(u[:, 0], side="right"), len(cum) - 1)
        return centres[k] + (u[:, 1:] - 0.5) * cell

    def __repr__(self) -> str:
        return f"OnTerrain({self.sensor!r}, terrain={self.terrain.key!r})"
