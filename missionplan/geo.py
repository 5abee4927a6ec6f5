"""The only place where degrees become metres.

WGS84 geodetic (lat_deg, lon_deg, h_m) <-> ECEF <-> local East-North-Up about a ``GeoOrigin``.
The transforms are the exact ellipsoidal ones (no flat-earth approximation), so a round trip
is accurate to well below a millimetre over the tens of kilometres a deployment spans.
Points in the ENU frame are taken to lie on the origin's tangent plane (z_enu = 0): targets
and ground footprints are planar, as in the method.
"""

from __future__ import annotations

import math

import numpy as np

from .types import GeoOrigin

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
_EP2 = (WGS84_A_M**2 - WGS84_B_M**2) / WGS84_B_M**2


def geodetic_to_ecef(lat_deg, lon_deg, h_m=0.0):
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    lon = np.radians(np.asarray(lon_deg, dtype=float))
    h = np.asarray(h_m, dtype=float)
    sin_lat = np.sin(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)
    x = (n + h) * np.cos(lat) * np.cos(lon)
    y = (n + h) * np.cos(lat) * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + h) * sin_lat
    return x, y, z


def ecef_to_geodetic(x, y, z):
    """Bowring's method followed by two Newton refinements (sub-micrometre near the surface)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    z = np.asarray(z, dtype=float)
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    theta = np.arctan2(z * WGS84_A_M, p * WGS84_B_M)
    lat = np.arctan2(z + _EP2 * WGS84_B_M * np.sin(theta) ** 3,
                     p - WGS84_E2 * WGS84_A_M * np.cos(theta) ** 3)
    for _ in range(2):
        sin_lat = np.sin(lat)
        n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)
        h = p / np.maximum(np.cos(lat), 1e-12) - n
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + h)))
    sin_lat = np.sin(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)
    h = p / np.maximum(np.cos(lat), 1e-12) - n
    return np.degrees(lat), np.degrees(lon), h


def _rotation(origin: GeoOrigin) -> np.ndarray:
    lat = np.radians(origin.lat_deg)
    lon = np.radians(origin.lon_deg)
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    # rows: east, north, up unit vectors in ECEF
    return np.array([[-so, co, 0.0],
                     [-sl * co, -sl * so, cl],
                     [cl * co, cl * so, sl]])


def to_enu(origin: GeoOrigin, lat_deg, lon_deg, h_m=None) -> np.ndarray:
    """WGS84 degrees -> (n, 3) ENU metres about ``origin``. ``h_m`` defaults to the origin's."""
    lat = np.atleast_1d(np.asarray(lat_deg, dtype=float))
    lon = np.atleast_1d(np.asarray(lon_deg, dtype=float))
    h = np.full(lat.shape, origin.alt_m) if h_m is None else np.broadcast_to(h_m, lat.shape)
    x, y, z = geodetic_to_ecef(lat, lon, h)
    x0, y0, z0 = geodetic_to_ecef(origin.lat_deg, origin.lon_deg, origin.alt_m)
    d = np.stack([x - x0, y - y0, z - z0], axis=-1)
    return d @ _rotation(origin).T


def to_enu_xy(origin: GeoOrigin, lat_deg, lon_deg) -> np.ndarray:
    """WGS84 degrees -> (n, 2) east/north metres on the origin's tangent plane."""
    return to_enu(origin, lat_deg, lon_deg)[:, :2]


def from_enu(origin: GeoOrigin, enu_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, 2) or (n, 3) ENU metres -> (lat_deg, lon_deg, h_m) arrays. Missing up is 0."""
    enu = np.atleast_2d(np.asarray(enu_m, dtype=float))
    if enu.shape[1] == 2:
        enu = np.column_stack([enu, np.zeros(len(enu))])
    d = enu @ _rotation(origin)
    x0, y0, z0 = geodetic_to_ecef(origin.lat_deg, origin.lon_deg, origin.alt_m)
    return ecef_to_geodetic(d[:, 0] + x0, d[:, 1] + y0, d[:, 2] + z0)


def from_enu_ground(origin: GeoOrigin, xy_enu_m) -> tuple[np.ndarray, np.ndarray]:
    """Points on the tangent plane -> (lat_deg, lon_deg) of the geodetic point below/above them.

    The tangent plane drops below the ellipsoid by d^2 / 2R (8 cm at 1 km); we return the
    latitude and longitude of the plane point, which is what "the point at east x, north y"
    means to a user, and is the exact inverse of ``to_enu_xy`` for ground points.
    """
    xy = np.atleast_2d(np.asarray(xy_enu_m, dtype=float))
    # Find the up offset u at which (x, y, u) has the origin's ellipsoidal height: u += h0 - h
    # converges in a few steps because the up axis and the height direction nearly coincide.
    up = np.zeros(len(xy))
    for _ in range(4):
        lat, lon, h = from_enu(origin, np.column_stack([xy, up]))
        up = up + (origin.alt_m - h)
    return lat, lon


def heading_enu_rad_to_yaw_deg(heading_enu_rad):
    """ENU heading (ccw from east) -> compass yaw (cw from north) in [0, 360)."""
    # Rounded to 1e-9 deg first so that a heading a hair past north reads 0, not 359.999999999.
    yaw = np.mod(np.round(90.0 - np.degrees(np.asarray(heading_enu_rad, dtype=float)), 9), 360.0)
    # mod can return 360.0 for tiny negative inputs
    return np.where(yaw >= 360.0, 0.0, yaw)


def yaw_deg_to_heading_enu_rad(yaw_deg):
    return np.radians(90.0 - np.asarray(yaw_deg, dtype=float))


def horizontal_distance_m(lat1_deg: float, lon1_deg: float, lat2_deg: float, lon2_deg: float) -> float:
    """Length of the WGS84 geodesic between two points, in metres (heights ignored).

    Vincenty's inverse formula: within 0.1 mm of the exact geodesic wherever it converges, which
    is everywhere except near-antipodal pairs (thousands of km apart, never within a deployment);
    there it falls back to the great circle on the mean sphere (R = 6371008.8 m, < 0.5 % off).
    Plain ``math`` on scalars: cheap enough for every telemetry message.
    """
    if (lat1_deg, lon1_deg) == (lat2_deg, lon2_deg):
        return 0.0
    f, b = WGS84_F, WGS84_B_M
    u1 = math.atan((1.0 - f) * math.tan(math.radians(lat1_deg)))
    u2 = math.atan((1.0 - f) * math.tan(math.radians(lat2_deg)))
    dl = math.radians((lon2_deg - lon1_deg + 180.0) % 360.0 - 180.0)
    su1, cu1, su2, cu2 = math.sin(u1), math.cos(u1), math.sin(u2), math.cos(u2)
    lam = dl
    for _ in range(200):
        sl, cl = math.sin(lam), math.cos(lam)
        sin_sigma = math.hypot(cu2 * sl, cu1 * su2 - su1 * cu2 * cl)
        if sin_sigma == 0.0:
            return 0.0                                   # coincident points
        cos_sigma = su1 * su2 + cu1 * cu2 * cl
        sigma = math.atan2(sin_sigma, cos_sigma)
        sin_alpha = cu1 * cu2 * sl / sin_sigma
        cos2_alpha = 1.0 - sin_alpha**2
        cos_2sm = cos_sigma - 2.0 * su1 * su2 / cos2_alpha if cos2_alpha != 0.0 else 0.0  # equatorial line
        c = f / 16.0 * cos2_alpha * (4.0 + f * (4.0 - 3.0 * cos2_alpha))
        prev = lam
        lam = dl + (1.0 - c) * f * sin_alpha * (
            sigma + c * sin_sigma * (cos_2sm + c * cos_sigma * (-1.0 + 2.0 * cos_2sm**2)))
        if abs(lam - prev) < 1e-12:
            break
    else:
        return _great_circle_m(lat1_deg, lon1_deg, lat2_deg, lon2_deg)
    u_sq = cos2_alpha * (WGS84_A_M**2 - b**2) / b**2
    big_a = 1.0 + u_sq / 16384.0 * (4096.0 + u_sq * (-768.0 + u_sq * (320.0 - 175.0 * u_sq)))
    big_b = u_sq / 1024.0 * (256.0 + u_sq * (-128.0 + u_sq * (74.0 - 47.0 * u_sq)))
    d_sigma = big_b * sin_sigma * (cos_2sm + big_b / 4.0 * (
        cos_sigma * (-1.0 + 2.0 * cos_2sm**2)
        - big_b / 6.0 * cos_2sm * (-3.0 + 4.0 * sin_sigma**2) * (-3.0 + 4.0 * cos_2sm**2)))
    return b * big_a * (sigma - d_sigma)


def _great_circle_m(lat1_deg: float, lon1_deg: float, lat2_deg: float, lon2_deg: float) -> float:
    p1, p2 = math.radians(lat1_deg), math.radians(lat2_deg)
    dp, dl = p2 - p1, math.radians(lon2_deg - lon1_deg)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * 6371008.8 * math.asin(min(1.0, math.sqrt(a)))
