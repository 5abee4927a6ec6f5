"""Pinhole camera on a gimbal: ground footprint and Johnson-criteria QoS.

Geometry. The camera sits at height ``h = altitude_m`` above the body origin. Its optical
axis lies in the x-z plane, pitched by ``pitch_deg`` (gimbal convention: 0 looks at the
horizon, -90 straight down), with no roll; at nadir the top of the image points to +x.
With theta = pitch the camera axes in the body frame are

    forward a = (cos theta, 0, sin theta),  image right r = (0, -1, 0),
    image down d = (sin theta, 0, -cos theta),

and pixel (u, v) looks along a + (u - cx)/fx r + (v - cy)/fy d. A ground point (x, y, 0)
has depth ``Zc = x cos theta - h sin theta`` along the optical axis and projects to

    u = cx - fx y / Zc,   v = cy + fy (x sin theta + h cos theta) / Zc.

Image rows map to ground lines of constant x (and constant depth), image columns to
straight lines, so the footprint, the ground seen by rows v_top..H and columns 0..W, is a
trapezoid whose parallel edges are perpendicular to the look direction. At nadir it is the
rectangle of size h W / fx (along y) by h H / fy (along x), i.e. h * sensor / focal.

Range limit. Rows at or above the horizon (v <= cy + fy tan theta) never meet the ground
and rows just below it meet it very far away, where nothing can be identified. The
footprint is therefore cut at a maximum forward ground range (measured along +x, so the
cut is an image row and the footprint stays a trapezoid): ``max_range_m`` when given,
otherwise the range at which the QoS falls to ``DEFAULT_QOS_FLOOR`` (1 %) of its value at
the footprint's near edge (the bottom image row, the best QoS the camera has). A note says
so whenever the cut removes part of the image.

QoS. The ground sampling distance of the pixel that sees a ground point is taken as the
square root of that pixel's ground area. For a pinhole camera this area is exactly
``Zc**3 / (fx fy h)`` (pixel solid angle cos^3(alpha)/(fx fy) times slant range squared
over the cosine of the incidence angle, h / slant range), so

    GSD = sqrt(Zc**3 / (fx fy h)),  N = target_size_m / (2 GSD) cycles,
    P = (N/N50)**E / (1 + (N/N50)**E),  E = 2.7 + 0.7 N/N50   (Johnson criteria),

the probability of identifying a target of ``target_size_m``. It depends on range and on
obliquity (both through Zc), is constant along image rows and decreases monotonically with
x: near ground counts more than far ground. At nadir the GSD is sqrt(h/fx * h/fy).

Over terrain (``qos_on_terrain``, ``footprint_on_terrain``, with a ``sensors.terrain.BodyTerrain``):
a ground point (x, y, z(x, y)) is seen when it projects inside the image, faces the camera and
the line of sight clears the ground; its pixel's ground area is ``Zc**3 / (fx fy |d . n|)``
(d the ray to it, n the slope's unit normal; on flat ground |d . n| = h, the formula above), so
the QoS uses the real slant range and incidence. The range cut keeps its meaning: the default
one (QoS at ``DEFAULT_QOS_FLOOR``) is a GSD bound, ``max_range_m`` a forward ground range; on
flat ground both reproduce the flat footprint.

Sampling: the footprint is cut into strips between image rows (uniform in v and geometric
in depth); on each strip the QoS is at most its value on the strip's near row, which is the
envelope of the shared rejection sampler (see ``sensors.base``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .base import SensorModel, check_points, check_positive, check_real, convex_contains
from .errors import SensorConfigError

DEFAULT_QOS_FLOOR = 0.01      # default range limit: QoS at 1 % of its near-edge value
TERRAIN_RANGE_FACTOR = 3.0    # over terrain: no ground beyond 3x the flat footprint's farthest slant range
_STRIPS_UNIFORM = 24          # sampler strips uniform in image rows ...
_STRIPS_GEOMETRIC = 40        # ... plus strips geometric in depth


def _log_logistic(s: float) -> float:
    """log(1 / (1 + exp(-s))) without overflow."""
    return -math.log1p(math.exp(-s)) if s >= 0 else s - math.log1p(math.exp(s))


class CameraModel(SensorModel):
    """A pinhole camera on a drone; see the module docstring for geometry and QoS."""

    kind = "camera"

    def __init__(self, *, image_width_px, image_height_px, fx_px, fy_px, cx_px=None, cy_px=None,
                 altitude_m, pitch_deg, target_size_m=0.75, n50_cycles=6.4, max_range_m=None):
        self.image_width_px = check_positive("image_width_px", image_width_px)
        self.image_height_px = check_positive("image_height_px", image_height_px)
        self.fx_px = check_positive("fx_px", fx_px)
        self.fy_px = check_positive("fy_px", fy_px)
        w, hgt = self.image_width_px, self.image_height_px
        self.cx_px = w / 2.0 if cx_px is None else check_real("cx_px", cx_px, low=0.0, high=w)
        self.cy_px = hgt / 2.0 if cy_px is None else check_real("cy_px", cy_px, low=0.0, high=hgt)
        self.altitude_m = check_positive("altitude_m", altitude_m)
        pitch = check_real("pitch_deg", pitch_deg)
        if not -90.0 <= pitch < 0.0:
            raise SensorConfigError(
                "pitch_deg",
                f"pitch_deg must be in [-90, 0) (gimbal convention: 0 looks at the horizon, "
                f"-90 straight down), got {pitch_deg!r}; the camera would not look at the ground")
        self.pitch_deg = pitch
        self.gimbal_pitch_deg = pitch
        self.target_size_m = check_positive("target_size_m", target_size_m)
        self.n50_cycles = check_positive("n50_cycles", n50_cycles)
        self.max_range_m = None if max_range_m is None else check_positive("max_range_m", max_range_m)
        self._sensor_size: dict[str, float] | None = None

        if pitch == -90.0:
            self._cos, self._sin = 0.0, -1.0
        else:
            th = math.radians(pitch)
            self._cos, self._sin = math.cos(th), math.sin(th)
        self._log_k = math.log(self.target_size_m * math.sqrt(self.fx_px * self.fy_px * self.altitude_m)
                               / (2.0 * self.n50_cycles))
        self._setup_footprint()

    @classmethod
    def from_sensor_size(cls, *, focal_length_mm, sensor_width_mm, sensor_height_mm,
                         image_width_px, image_height_px, altitude_m, pitch_deg, **kw) -> "CameraModel":
        """Build from the lens focal length and the sensor size: fx = f W / sensor_width,
        fy = f H / sensor_height (pixels). Other keywords as for the constructor."""
        f_mm = check_positive("focal_length_mm", focal_length_mm)
        sw_mm = check_positive("sensor_width_mm", sensor_width_mm)
        sh_mm = check_positive("sensor_height_mm", sensor_height_mm)
        w = check_positive("image_width_px", image_width_px)
        hgt = check_positive("image_height_px", image_height_px)
        cam = cls(image_width_px=w, image_height_px=hgt, fx_px=f_mm * w / sw_mm,
                  fy_px=f_mm * hgt / sh_mm, altitude_m=altitude_m, pitch_deg=pitch_deg, **kw)
        cam._sensor_size = {"focal_length_mm": f_mm, "sensor_width_mm": sw_mm,
                            "sensor_height_mm": sh_mm}
        return cam

    # ------------------------------------------------------------------ projection

    def depth_m(self, points_body_m: np.ndarray) -> np.ndarray:
        """(n,) depth along the optical axis of ground points (> 0 in front of the camera)."""
        pts = check_points(points_body_m)
        return pts[:, 0] * self._cos - self.altitude_m * self._sin

    def ground_to_pixel(self, points_body_m: np.ndarray) -> np.ndarray:
        """(n, 2) pixel coordinates (u, v) of ground points; NaN behind the camera."""
        pts = check_points(points_body_m)
        zc = pts[:, 0] * self._cos - self.altitude_m * self._sin
        with np.errstate(divide="ignore", invalid="ignore"):
            zc = np.where(zc > 0, zc, np.nan)
            u = self.cx_px - self.fx_px * pts[:, 1] / zc
            v = self.cy_px + self.fy_px * (pts[:, 0] * self._sin + self.altitude_m * self._cos) / zc
        return np.column_stack([u, v])

    def pixel_to_ground(self, uv_px: np.ndarray) -> np.ndarray:
        """(n, 2) ground points seen by pixels (u, v); NaN for pixels at or above the horizon."""
        uv = check_points(uv_px)
        xn = (uv[:, 0] - self.cx_px) / self.fx_px
        yn = (uv[:, 1] - self.cy_px) / self.fy_px
        den = yn * self._cos - self._sin
        with np.errstate(divide="ignore", invalid="ignore"):
            zc = np.where(den > 0, self.altitude_m / den, np.nan)
        return np.column_stack([zc * (self._cos + yn * self._sin), -zc * xn])

    def _depth_of_row(self, v: float) -> float:
        den = (v - self.cy_px) / self.fy_px * self._cos - self._sin
        return self.altitude_m / den if den > 0 else math.inf

    def _x_of_row(self, v: float) -> float:
        yn = (v - self.cy_px) / self.fy_px
        return self._depth_of_row(v) * (self._cos + yn * self._sin)

    def _row_of_depth(self, zc: float) -> float:
        """Image row whose ground line has depth zc (needs cos(pitch) > 0)."""
        return self.cy_px + self.fy_px * (self.altitude_m / zc + self._sin) / self._cos

    def _row_of_x(self, x_m: float) -> float:
        h, c, s = self.altitude_m, self._cos, self._sin
        return self.cy_px + self.fy_px * (x_m * s + h * c) / (x_m * c - h * s)

    # ------------------------------------------------------------------ QoS

    def gsd_m(self, points_body_m: np.ndarray) -> np.ndarray:
        """(n,) ground sampling distance sqrt(pixel ground area) at ground points (inf behind)."""
        zc = self.depth_m(points_body_m)
        with np.errstate(invalid="ignore"):
            return np.where(zc > 0, np.sqrt(np.maximum(zc, 0.0) ** 3
                                            / (self.fx_px * self.fy_px * self.altitude_m)), np.inf)

    def _johnson_exponent_arg(self, zc: np.ndarray) -> np.ndarray:
        """s = E ln(N/N50) at depth zc, so that P = 1 / (1 + exp(-s))."""
        # N / N50 = target / (2 N50 GSD) = k zc**-1.5 with k = target sqrt(fx fy h) / (2 N50)
        lr = self._log_k - 1.5 * np.log(zc)
        return (2.7 + 0.7 * np.exp(lr)) * lr

    def _p_of_depth(self, zc: np.ndarray) -> np.ndarray:
        s = self._johnson_exponent_arg(np.asarray(zc, dtype=float))
        with np.errstate(over="ignore"):
            return 1.0 / (1.0 + np.exp(-s))

    def _qos_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        zc = x * self._cos - self.altitude_m * self._sin
        return self._p_of_depth(np.maximum(zc, 1e-300))

    # ------------------------------------------------------------------ footprint

    def _default_range_depth(self) -> float:
        """Depth at which the QoS is DEFAULT_QOS_FLOOR times its near-edge value."""
        z_near = self._depth_of_row(self.image_height_px)
        s_near = float(self._johnson_exponent_arg(np.array([z_near]))[0])
        log_q = math.log(DEFAULT_QOS_FLOOR) + _log_logistic(s_near)
        target = log_q if log_q < -30 else log_q - math.log1p(-math.exp(log_q))  # logit(q)

        def f(lr: float) -> float:
            return (2.7 + 0.7 * math.exp(lr)) * lr - target

        hi = self._log_k - 1.5 * math.log(z_near)      # ln(N/N50) at the near edge, f(hi) > 0
        lo = min(target / 2.7 - 1.0, hi - 1.0)
        while f(lo) > 0:  # pragma: no cover - the bracket above always holds
            lo = 2.0 * lo - 1.0
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if f(mid) > 0:
                hi = mid
            else:
                lo = mid
            if hi - lo < 1e-13:
                break
        ratio = math.exp(0.5 * (lo + hi))
        gsd = self.target_size_m / (2.0 * self.n50_cycles * ratio)
        return (gsd * gsd * self.fx_px * self.fy_px * self.altitude_m) ** (1.0 / 3.0)

    def _setup_footprint(self) -> None:
        w, hgt, c = self.image_width_px, self.image_height_px, self._cos
        horizon_row = -math.inf if c <= 0 else self.cy_px + self.fy_px * self._sin / c
        self.horizon_row_px = horizon_row
        near_x = self._x_of_row(hgt)

        clip_row = -math.inf
        if self.max_range_m is not None:
            clip_row = self._row_of_x(self.max_range_m)
            if clip_row >= hgt or self.max_range_m <= near_x:
                raise SensorConfigError(
                    "max_range_m",
                    f"max_range_m = {self.max_range_m:g} m is not beyond the footprint's near "
                    f"edge at x = {near_x:.3f} m; the footprint would be empty")
            source = "range set by max_range_m"
        elif c > 0:
            z_far = self._default_range_depth()
            if z_far > self._depth_of_row(hgt):
                clip_row = self._row_of_depth(z_far)
            source = (f"default range, where QoS falls to {DEFAULT_QOS_FLOOR:.0%} "
                      f"of its near-edge value")
        self.v_top_px = max(0.0, clip_row)
        if not self.v_top_px > horizon_row:  # pragma: no cover - a finite range is below the horizon
            raise SensorConfigError("pitch_deg", f"pitch_deg = {self.pitch_deg:g}: no ground in view")

        notes = []
        if self.v_top_px > 0.0:
            self.range_limit_m = self._x_of_row(self.v_top_px)
            why = "image rows above the horizon" if horizon_row >= 0.0 else "grazing far image rows cut"
            notes.append(f"footprint clipped at max range {self.range_limit_m:.1f} m ({why}; {source})")
        else:
            self.range_limit_m = None
        self.notes = tuple(notes)

        corners = np.array([[w, hgt], [w, self.v_top_px], [0.0, self.v_top_px], [0.0, hgt]])
        self._poly = self.pixel_to_ground(corners)
        if not np.all(np.isfinite(self._poly)):  # pragma: no cover - guarded above
            raise SensorConfigError("pitch_deg", f"pitch_deg = {self.pitch_deg:g}: no ground in view")
        self._scale_m = float(np.max(np.abs(self._poly))) + self.altitude_m
        self._tol_m = 1e-9 * self._scale_m

    def footprint_body_m(self) -> np.ndarray:
        return self._poly.copy()

    def contains(self, points_body_m: np.ndarray) -> np.ndarray:
        return convex_contains(self._poly, check_points(points_body_m), self._tol_m)

    @property
    def near_edge_m(self) -> float:
        """Forward ground distance of the footprint's near edge (bottom image row)."""
        return float(self._poly[0, 0])

    @property
    def far_edge_m(self) -> float:
        """Forward ground distance of the footprint's far edge (top row after clipping)."""
        return float(self._poly[1, 0])

    @property
    def hfov_deg(self) -> float:
        return math.degrees(math.atan(self.cx_px / self.fx_px)
                            + math.atan((self.image_width_px - self.cx_px) / self.fx_px))

    @property
    def vfov_deg(self) -> float:
        return math.degrees(math.atan(self.cy_px / self.fy_px)
                            + math.atan((self.image_height_px - self.cy_px) / self.fy_px))

    def _tiles(self) -> tuple[np.ndarray, np.ndarray]:
        hgt, w = self.image_height_px, self.image_width_px
        rows = [np.linspace(self.v_top_px, hgt, _STRIPS_UNIFORM + 1)]
        z_top, z_bot = self._depth_of_row(self.v_top_px), self._depth_of_row(hgt)
        if self._cos > 0 and z_top > z_bot * (1 + 1e-9):
            zs = np.geomspace(z_bot, z_top, _STRIPS_GEOMETRIC + 1)[1:-1]
            rows.append(self.cy_px + self.fy_px * (self.altitude_m / zs + self._sin) / self._cos)
        v = np.unique(np.clip(np.concatenate(rows), self.v_top_px, hgt))
        far, near = v[:-1], v[1:]
        g = lambda uu, vv: self.pixel_to_ground(np.column_stack([uu, vv]))  # noqa: E731
        zero, full = np.zeros_like(far), np.full_like(far, w)
        near_r, far_r, far_l, near_l = g(full, near), g(full, far), g(zero, far), g(zero, near)
        tri = np.concatenate([np.stack([near_r, far_r, far_l], axis=1),
                              np.stack([near_r, far_l, near_l], axis=1)])
        z_near_row = near_r[:, 0] * self._cos - self.altitude_m * self._sin
        bound = self._p_of_depth(z_near_row) * (1.0 + 1e-9)
        return tri, np.concatenate([bound, bound])

    # ------------------------------------------------------------------ over terrain

    def _p_of_gsd(self, gsd_m: np.ndarray) -> np.ndarray:
        """Johnson identification probability at a ground sampling distance (any geometry)."""
        lr = math.log(self.target_size_m / (2.0 * self.n50_cycles)) - np.log(np.asarray(gsd_m, dtype=float))
        s = (2.7 + 0.7 * np.exp(lr)) * lr
        with np.errstate(over="ignore"):
            return 1.0 / (1.0 + np.exp(-s))

    def _terrain_limits(self) -> tuple[float | None, float | None, float]:
        """(GSD limit, forward x limit, slant range limit) of the footprint over terrain.

        The flat footprint's range cut carried over by what it means: the default cut (QoS at
        ``DEFAULT_QOS_FLOOR`` of the near edge's) is a GSD bound, so it becomes "GSD at most the
        flat far edge's"; ``max_range_m`` stays a forward ground range. Both equal the flat cut
        on flat ground. Ground farther than ``TERRAIN_RANGE_FACTOR`` times the flat footprint's
        farthest slant range is not searched (nor counted)."""
        gsd_limit = None
        if self.max_range_m is None and self.v_top_px > 0.0:
            gsd_limit = float(self.gsd_m(self._poly[[1]])[0])
        h = self.altitude_m
        slant = float(np.max(np.sqrt(np.sum(self._poly ** 2, axis=1) + h * h)))
        limit = TERRAIN_RANGE_FACTOR * slant
        if gsd_limit is not None:
            # GSD^2 = Zc^3 / (fx fy |d.n|) >= r^2 cos^3(alpha_max) / (fx fy): r is bounded
            ex = max(self.cx_px, self.image_width_px - self.cx_px) / self.fx_px
            ey = max(self.cy_px, self.image_height_px - self.cy_px) / self.fy_px
            cos_a = 1.0 / math.sqrt(1.0 + ex * ex + ey * ey)
            limit = min(limit, gsd_limit * math.sqrt(self.fx_px * self.fy_px) / cos_a ** 1.5)
        return gsd_limit, self.max_range_m, limit

    def terrain_reach_m(self) -> float:
        """No ground farther than this (horizontally) is in the footprint over any terrain."""
        return self._terrain_limits()[2]

    def _axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c, s = self._cos, self._sin
        return np.array([c, 0.0, s]), np.array([0.0, -1.0, 0.0]), np.array([s, 0.0, -c])

    def _terrain_eval(self, pts: np.ndarray, terrain) -> tuple[np.ndarray, np.ndarray]:
        """(mask of points seen, their GSD) for body points on the terrain."""
        n = len(pts)
        z = terrain.height(pts)
        fwd, right, down = self._axes()
        eye = np.array([0.0, 0.0, self.altitude_m])
        d = np.column_stack([pts, z]) - eye
        zc = d @ fwd
        gsd = np.full(n, np.inf)
        with np.errstate(invalid="ignore", divide="ignore"):
            u = self.cx_px + self.fx_px * (d @ right) / zc
            v = self.cy_px + self.fy_px * (d @ down) / zc
        tol = 1e-6
        ok = (np.isfinite(z) & (zc > 0) & (u >= -tol) & (u <= self.image_width_px + tol)
              & (v >= -tol) & (v <= self.image_height_px + tol))
        gsd_limit, x_limit, slant_limit = self._terrain_limits()
        if x_limit is not None:
            ok &= pts[:, 0] <= x_limit * (1 + 1e-12) + self._tol_m
        ok &= np.linalg.norm(d, axis=1) <= slant_limit
        idx = np.flatnonzero(ok)
        if idx.size:
            facing = -np.einsum("ij,ij->i", d[idx], terrain.normal(pts[idx]))
            good = facing > 0
            g = np.full(idx.size, np.inf)
            g[good] = np.sqrt(zc[idx][good] ** 3 / (self.fx_px * self.fy_px * facing[good]))
            if gsd_limit is not None:
                good &= g <= gsd_limit * (1 + 1e-9)
            seen = idx[good]
            if seen.size:
                vis = terrain.visible(eye, np.column_stack([pts[seen], z[seen]]))
                seen = seen[vis]
            ok[:] = False
            ok[seen] = True
            gsd[idx] = g
        return ok, gsd

    def qos_on_terrain(self, points_body_m, terrain) -> np.ndarray:
        """(n,) detection probability of targets on the terrain at body points (x, y): the same
        Johnson model with the pixel's real ground area (slant range, incidence on the local
        slope), 0 outside the image, beyond the range cut, or hidden behind the ground."""
        pts = check_points(points_body_m)
        ok, gsd = self._terrain_eval(pts, terrain)
        out = np.zeros(len(pts))
        if ok.any():
            out[ok] = np.clip(self._p_of_gsd(gsd[ok]), 0.0, 1.0)
        return out

    def gsd_on_terrain(self, points_body_m, terrain) -> np.ndarray:
        """(n,) ground sampling distance (sqrt of the pixel's ground area on the local slope,
        ``sqrt(Zc^3 / (fx fy |d.n|))``) at body points on the terrain; inf where not seen."""
        ok, gsd = self._terrain_eval(check_points(points_body_m), terrain)
        return np.where(ok, gsd, np.inf)

    def contains_on_terrain(self, points_body_m, terrain) -> np.ndarray:
        """(n,) the ground at body points is seen (in the image, in range, not hidden)."""
        return self._terrain_eval(check_points(points_body_m), terrain)[0]

    def _ray_dirs(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        fwd, right, down = self._axes()
        xn = (np.asarray(u, dtype=float) - self.cx_px) / self.fx_px
        yn = (np.asarray(v, dtype=float) - self.cy_px) / self.fy_px
        return fwd[None, :] + xn[:, None] * right[None, :] + yn[:, None] * down[None, :]

    def _hits_ok(self, hits: np.ndarray, eye: np.ndarray, terrain) -> np.ndarray:
        """(n,) ray hits inside the range cut (``_terrain_limits``)."""
        gsd_limit, x_limit, _ = self._terrain_limits()
        ok = np.all(np.isfinite(hits), axis=1)
        if x_limit is not None:
            ok &= ~(hits[:, 0] > x_limit * (1 + 1e-12) + self._tol_m)
        if gsd_limit is not None and ok.any():
            fwd, _, _ = self._axes()
            idx = np.flatnonzero(ok)
            d = hits[idx] - eye
            zc = d @ fwd
            facing = -np.einsum("ij,ij->i", d, terrain.normal(hits[idx, :2]))
            with np.errstate(invalid="ignore", divide="ignore"):
                g = np.where(facing > 0, np.sqrt(np.maximum(zc, 0.0) ** 3
                                                 / (self.fx_px * self.fy_px * facing)), np.inf)
            ok[idx] = g <= gsd_limit * (1 + 1e-9)
        return ok

    def footprint_on_terrain(self, terrain, *, columns: int = 17, rows: int = 48) -> np.ndarray:
        """(P, 2) outline of the ground the image sees over the terrain, counter-clockwise in
        the body frame like ``footprint_body_m`` (near right, far right, far left, near left),
        projected on the horizontal: each image column's rays from the bottom row up, cut where
        the ground leaves the range (``_terrain_limits``), each ray meeting the ground at its
        first intersection. On flat ground it is the flat trapezoid. Ground hidden behind a ridge
        inside the outline is left out by ``qos_on_terrain``, not by the outline."""
        eye = np.array([0.0, 0.0, self.altitude_m])
        _, _, slant_limit = self._terrain_limits()
        w, hgt = self.image_width_px, self.image_height_px
        us = np.linspace(w, 0.0, columns)
        vs = np.linspace(hgt, 0.0, rows)
        uu, vv = np.meshgrid(us, vs, indexing="ij")
        hits = terrain.cast(eye, self._ray_dirs(uu.ravel(), vv.ravel()), slant_limit)
        good = self._hits_ok(hits, eye, terrain).reshape(columns, rows)
        hits = hits.reshape(columns, rows, 3)
        first_bad = np.where(good.all(axis=1), rows, np.argmin(good, axis=1))
        kept = first_bad > 0                       # the column sees ground at its bottom row
        if not kept.any():
            return np.zeros((0, 2))
        # the top of each column: bisect between its last good row and its first bad one
        lim_v = np.full(columns, 0.0)
        lim_hit = np.full((columns, 3), np.nan)
        cut = np.flatnonzero(kept & (first_bad < rows))
        full = np.flatnonzero(kept & (first_bad == rows))
        lim_hit[full] = hits[full, rows - 1]
        if cut.size:
            lo = vs[first_bad[cut] - 1]            # good (lower in the image: larger v)
            hi = vs[first_bad[cut]]                # bad
            best = hits[cut, first_bad[cut] - 1].copy()
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                hm = terrain.cast(eye, self._ray_dirs(us[cut], mid), slant_limit)
                ok = self._hits_ok(hm, eye, terrain)
                lo = np.where(ok, mid, lo)
                hi = np.where(ok, hi, mid)
                best[ok] = hm[ok]
            lim_v[cut] = lo
            lim_hit[cut] = best
        ring: list[np.ndarray] = []
        cols_kept = np.flatnonzero(kept)
        a, b = int(cols_kept[0]), int(cols_kept[-1])    # the right-most and left-most columns
        # right side, from the bottom row up to its top
        ring += [hits[a, k, :2] for k in range(first_bad[a]) if vs[k] > lim_v[a]]
        ring += [lim_hit[c, :2] for c in cols_kept]     # the far edge, right to left
        ring += [hits[b, k, :2] for k in range(first_bad[b] - 1, -1, -1) if vs[k] > lim_v[b]]
        ring += [hits[c, 0, :2] for c in cols_kept[::-1] if c not in (a, b)]  # near edge
        poly = np.asarray(ring, dtype=float)
        keep = np.ones(len(poly), dtype=bool)
        keep[1:] = np.any(np.abs(np.diff(poly, axis=0)) > 1e-9, axis=1)
        return poly[keep]

    # ------------------------------------------------------------------ record

    def _describe(self) -> dict[str, Any]:
        poly = self._poly
        near = poly[[0]]
        far = poly[[1]]
        d: dict[str, Any] = {
            "image_width_px": self.image_width_px,
            "image_height_px": self.image_height_px,
            "fx_px": self.fx_px,
            "fy_px": self.fy_px,
            "cx_px": self.cx_px,
            "cy_px": self.cy_px,
            "pitch_deg": self.pitch_deg,
            "hfov_deg": self.hfov_deg,
            "vfov_deg": self.vfov_deg,
            "target_size_m": self.target_size_m,
            "n50_cycles": self.n50_cycles,
            "max_range_m": self.max_range_m,
            "range_limit_m": None if self.range_limit_m is None else float(self.range_limit_m),
            "near_edge_m": self.near_edge_m,
            "far_edge_m": self.far_edge_m,
            "gsd_near_m": float(self.gsd_m(near)[0]),
            "gsd_far_m": float(self.gsd_m(far)[0]),
            "qos_near": float(self._qos_inside(near)[0]),
            "qos_far": float(self._qos_inside(far)[0]),
            "qos_model": "johnson-identification(gsd=sqrt(pixel ground area))",
        }
        if self._sensor_size is not None:
            d.update(self._sensor_size)
        return d
