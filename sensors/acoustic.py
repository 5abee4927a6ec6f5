"""Directional acoustic receiver: cardioid footprint and QoS.

A receiver at the body origin with a cardioid directivity pointing along +x. At bearing phi
(from +x, counter-clockwise) its gain is G(phi) = (1 + cos phi) / 2 and its detection range
is ``max_range_m * G(phi)`` (the cardioid boundary); it hears nothing closer than
``min_range_m``. The footprint is the cardioid clipped by the annulus,

    min_range_m <= r <= max_range_m * G(phi),   |phi| <= phi_c,  cos phi_c = 2 D_min / D_max - 1,

a crescent that is simply connected (the cardioid's cusp sits at the origin). Ranges are
horizontal ground ranges; ``altitude_m`` is recorded for the mission but does not change
them.

QoS (a documented variant of "cardioid gain x range attenuation"): the gain times a linear
attenuation evaluated at the gain-scaled range rho = r / G(phi),

    qos = G(phi) * (D_max - rho) / (D_max - D_min) = (D_max G(phi) - r) / (D_max - D_min),

which is 1 straight ahead at the minimum range, falls linearly along each bearing and is 0
on the cardioid boundary, so it is continuous over the footprint.

Polygon: the outer boundary is sampled at ``arc_segments`` equal bearing steps over
[-phi_c, phi_c] and the inner circle at the same bearings; the polygon (outer arc
counter-clockwise, inner arc back) is the footprint, and the QoS is 0 outside it.
``contains`` finds a point's bearing step and tests it against that step's two chords, so
it costs O(n), not O(n * vertices).

Sampling: each bearing step is split into radial cells (convex quadrilaterals between
interpolated chords); the envelope on a cell uses the largest gain over its bearings and
the smallest distance from the origin to the cell (see ``sensors.base``).
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from .base import SensorModel, check_points, check_real
from .errors import SensorConfigError

_RADIAL_CELLS = 8


def _segment_distance(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Distance from the origin to segments p[i]-q[i]."""
    d = q - p
    dd = np.einsum("ij,ij->i", d, d)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(dd > 0, -np.einsum("ij,ij->i", p, d) / dd, 0.0)
    t = np.clip(t, 0.0, 1.0)
    return np.hypot(*(p + t[:, None] * d).T)


class AcousticModel(SensorModel):
    """A cardioid acoustic receiver; see the module docstring."""

    kind = "acoustic"

    def __init__(self, *, min_range_m, max_range_m, altitude_m=0.0, arc_segments=64):
        self.min_range_m = check_real("min_range_m", min_range_m, low=0.0)
        self.max_range_m = check_real("max_range_m", max_range_m, low=0.0, low_open=True)
        if not self.max_range_m > self.min_range_m:
            raise SensorConfigError(
                "max_range_m", f"max_range_m must be > min_range_m = {self.min_range_m:g}, "
                f"got {max_range_m!r}")
        self.altitude_m = check_real("altitude_m", altitude_m, low=0.0)
        if (isinstance(arc_segments, bool) or not isinstance(arc_segments, numbers.Integral)
                or not 8 <= arc_segments <= 4096):
            raise SensorConfigError("arc_segments",
                                    f"arc_segments must be a whole number in [8, 4096], got {arc_segments!r}")
        self.arc_segments = int(arc_segments)
        self.gimbal_pitch_deg = None
        notes = []
        if self.altitude_m > 0:
            notes.append(f"ranges are horizontal; altitude {self.altitude_m:g} m does not change them")
        self.notes = tuple(notes)

        d_min, d_max, m = self.min_range_m, self.max_range_m, self.arc_segments
        self.half_angle_rad = math.acos(max(-1.0, min(1.0, 2.0 * d_min / d_max - 1.0)))
        self._step = 2.0 * self.half_angle_rad / m
        phi = -self.half_angle_rad + self._step * np.arange(m + 1)
        dirs = np.column_stack([np.cos(phi), np.sin(phi)])
        self._phi = phi
        self._outer = (d_max * self.gain(phi))[:, None] * dirs
        self._inner = d_min * dirs
        self._outer[[0, -1]] = self._inner[[0, -1]]  # the arcs meet where D_max G = D_min
        if d_min > 0:
            poly = np.concatenate([self._outer, self._inner[-2:0:-1]])
        else:  # the whole cardioid: both ends of the outer arc are the cusp at the origin
            poly = self._outer[:-1]
        self._poly = poly
        self._tol_m = 1e-9 * d_max
        # chord k as a*x + b*y + c = signed distance, >= 0 on the footprint side
        self._outer_lines = self._lines(self._outer[:-1], self._outer[1:])
        self._inner_lines = self._lines(self._inner[1:], self._inner[:-1])
        r_in = d_min * math.cos(0.5 * self._step) - self._tol_m
        self._r2_min = r_in * r_in if r_in > 0 else 0.0

    @staticmethod
    def _lines(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Left-hand unit normals of the directed segments p -> q (zero for empty ones)."""
        e = q - p
        length = np.hypot(e[:, 0], e[:, 1])
        # e / length, not e * (1 / length): for a sub-normal chord (min_range_m ~ 1e-311) the
        # reciprocal overflows to inf and the normal becomes NaN; the quotient stays <= 1
        nonzero = length > 0
        safe = np.where(nonzero, length, 1.0)
        a = np.where(nonzero, -e[:, 1] / safe, 0.0)
        b = np.where(nonzero, e[:, 0] / safe, 0.0)
        return a, b, -(a * p[:, 0] + b * p[:, 1])

    # ------------------------------------------------------------------ model

    @staticmethod
    def gain(bearing_rad: np.ndarray) -> np.ndarray:
        """Cardioid gain (1 + cos bearing) / 2 in [0, 1]."""
        return 0.5 * (1.0 + np.cos(bearing_rad))

    def detection_range_m(self, bearing_rad: np.ndarray) -> np.ndarray:
        """Range of the cardioid boundary at a bearing: max_range_m * gain."""
        return self.max_range_m * self.gain(bearing_rad)

    def _qos_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        # D_max G - r = D_max (1 + x / r) / 2 - r = (D_max (r + x) / 2 - r^2) / r
        r = np.hypot(x, y)
        with np.errstate(invalid="ignore", divide="ignore"):
            q = (0.5 * self.max_range_m * (r + x) - r * r) / (r * (self.max_range_m - self.min_range_m))
        q = np.clip(q, 0.0, 1.0)
        q[~(r > 0)] = 0.0
        return q

    # ------------------------------------------------------------------ footprint

    def footprint_body_m(self) -> np.ndarray:
        return self._poly.copy()

    def contains(self, points_body_m: np.ndarray) -> np.ndarray:
        pts = check_points(points_body_m)
        x, y = pts[:, 0], pts[:, 1]
        tol = self._tol_m
        r2 = x * x + y * y
        ok = (r2 <= (self.max_range_m + tol) ** 2) & (r2 >= self._r2_min)
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            return ok
        x, y = x[idx], y[idx]
        phi = np.arctan2(y, x)
        k = np.clip(np.floor((phi + self.half_angle_rad) / self._step).astype(np.int64),
                    0, self.arc_segments - 1)
        # signed distances to the step's outer and inner chords (inside >= 0)
        a, b, c = self._outer_lines
        good = a[k] * x + b[k] * y + c[k] >= -tol
        a, b, c = self._inner_lines
        good &= a[k] * x + b[k] * y + c[k] >= -tol
        # the bearing window, with the same tolerance as a distance at the tip
        over = np.abs(phi) - self.half_angle_rad
        good &= (over <= 0) | ((over < 0.5 * math.pi) & (np.sqrt(r2[idx]) * np.sin(over) <= tol))
        ok[idx] = good
        return ok

    def _tiles(self) -> tuple[np.ndarray, np.ndarray]:
        s = np.linspace(0.0, 1.0, _RADIAL_CELLS + 1)
        # chord points: [bearing k, level j]
        pts = self._inner[:, None, :] + s[None, :, None] * (self._outer - self._inner)[:, None, :]
        a = pts[:-1, :-1].reshape(-1, 2)   # ray k, level j
        b = pts[:-1, 1:].reshape(-1, 2)    # ray k, level j+1
        c = pts[1:, 1:].reshape(-1, 2)     # ray k+1, level j+1
        d = pts[1:, :-1].reshape(-1, 2)    # ray k+1, level j
        r_min = np.minimum.reduce([_segment_distance(a, b), _segment_distance(b, c),
                                   _segment_distance(c, d), _segment_distance(d, a)])
        phi0 = np.repeat(self._phi[:-1], _RADIAL_CELLS)
        phi1 = np.repeat(self._phi[1:], _RADIAL_CELLS)
        closest = np.where((phi0 <= 0) & (phi1 >= 0), 0.0, np.minimum(np.abs(phi0), np.abs(phi1)))
        g_max = self.gain(closest)
        bound = np.clip((self.max_range_m * g_max - r_min) / (self.max_range_m - self.min_range_m),
                        0.0, 1.0) * (1.0 + 1e-9)
        tri = np.concatenate([np.stack([a, d, c], axis=1), np.stack([a, c, b], axis=1)])
        return tri, np.concatenate([bound, bound])

    # ------------------------------------------------------------------ over terrain

    def _terrain_range(self, pts: np.ndarray, terrain) -> tuple[np.ndarray, np.ndarray]:
        """(3-D range from the receiver, bearing) of targets on the terrain at body points."""
        z = terrain.height(pts)
        r = np.sqrt(pts[:, 0] ** 2 + pts[:, 1] ** 2 + (z - self.altitude_m) ** 2)
        return r, np.arctan2(pts[:, 1], pts[:, 0])

    def terrain_reach_m(self) -> float:
        """No ground farther than this (horizontally) is heard over any terrain."""
        return self.max_range_m

    def contains_on_terrain(self, points_body_m, terrain) -> np.ndarray:
        """(n,) targets on the terrain at body points within the cardioid, by 3-D range (sound
        is taken to reach round ridges: no line of sight is asked for)."""
        pts = check_points(points_body_m)
        r, phi = self._terrain_range(pts, terrain)
        tol = self._tol_m
        with np.errstate(invalid="ignore"):
            return (np.isfinite(r) & (np.abs(phi) <= self.half_angle_rad + 1e-12)
                    & (r >= self.min_range_m - tol) & (r <= self.max_range_m * self.gain(phi) + tol))

    def qos_on_terrain(self, points_body_m, terrain) -> np.ndarray:
        """(n,) the cardioid QoS with the 3-D range from the receiver (``altitude_m`` above the
        body origin's reference) to the target on the terrain; the bearing stays horizontal.
        On flat ground with ``altitude_m`` 0 it is ``qos``."""
        pts = check_points(points_body_m)
        r, phi = self._terrain_range(pts, terrain)
        inside = self.contains_on_terrain(pts, terrain)
        out = np.zeros(len(pts))
        if inside.any():
            q = (self.max_range_m * self.gain(phi[inside]) - r[inside]) / (self.max_range_m - self.min_range_m)
            out[inside] = np.clip(q, 0.0, 1.0)
        return out

    def footprint_on_terrain(self, terrain) -> np.ndarray:
        """(P, 2) the crescent over the terrain at the polygon's bearings: on each bearing the
        horizontal distances where the 3-D range reaches ``max_range_m * gain`` and
        ``min_range_m`` (bisection, to a millimetre)."""
        phi = self._phi
        dirs = np.column_stack([np.cos(phi), np.sin(phi)])

        def root(limit: np.ndarray) -> np.ndarray:
            lo, hi = np.zeros(len(phi)), limit.copy()
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                r, _ = self._terrain_range(mid[:, None] * dirs, terrain)
                over = ~(r < limit)                 # NaN (unknown ground) counts as out of range
                hi = np.where(over, mid, hi)
                lo = np.where(over, lo, mid)
                if float(np.max(hi - lo)) < 1e-3:
                    break
            return lo

        outer = root(self.max_range_m * self.gain(phi))[:, None] * dirs
        inner = root(np.full(len(phi), self.min_range_m))[:, None] * dirs
        outer[[0, -1]] = inner[[0, -1]]
        if self.min_range_m > 0:
            return np.concatenate([outer, inner[-2:0:-1]])
        return outer[:-1]

    # ------------------------------------------------------------------ record

    def _describe(self) -> dict[str, Any]:
        return {
            "min_range_m": self.min_range_m,
            "max_range_m": self.max_range_m,
            "arc_segments": self.arc_segments,
            "half_angle_deg": math.degrees(self.half_angle_rad),
            "gain_model": "cardioid (1 + cos bearing) / 2",
            "qos_model": "gain * linear attenuation at gain-scaled range: "
                         "(max_range_m * gain - r) / (max_range_m - min_range_m)",
        }
