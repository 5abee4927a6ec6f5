import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from missionplan import geo
from missionplan.types import GeoOrigin


@settings(max_examples=60, deadline=None)
@given(lat0=st.floats(-80, 80), lon0=st.floats(-179, 179),
       dx=st.floats(-20000, 20000), dy=st.floats(-20000, 20000))
def test_ground_round_trip(lat0, lon0, dx, dy):
    origin = GeoOrigin(lat0, lon0, 12.0)
    lat, lon = geo.from_enu_ground(origin, [[dx, dy]])
    back = geo.to_enu_xy(origin, lat, lon)
    assert np.allclose(back, [[dx, dy]], atol=1e-4)


def test_known_distances():
    # One degree of latitude at the equator is 110574.4 m on WGS84; one of longitude 111319.5 m.
    o = GeoOrigin(0.0, 0.0)
    xy = geo.to_enu_xy(o, [0.5, 0.0], [0.0, 0.5])
    assert xy[0, 1] == pytest.approx(110574.4 / 2, rel=2e-4)
    assert xy[1, 0] == pytest.approx(111319.5 / 2, rel=2e-4)
    assert abs(xy[0, 0]) < 1e-6 and abs(xy[1, 1]) < 50  # north is +y, east is +x


def test_east_is_x_north_is_y():
    o = GeoOrigin(33.6, -117.8)
    xy = geo.to_enu_xy(o, [33.601, 33.6], [-117.8, -117.799])
    assert xy[0, 1] > 100 and abs(xy[0, 0]) < 1
    assert xy[1, 0] > 90 and abs(xy[1, 1]) < 1


def test_ecef_round_trip_with_height():
    lat, lon, h = 47.3, 8.5, 432.1
    x, y, z = geo.geodetic_to_ecef(lat, lon, h)
    la, lo, hh = geo.ecef_to_geodetic(x, y, z)
    assert la == pytest.approx(lat, abs=1e-10) and lo == pytest.approx(lon, abs=1e-10)
    assert hh == pytest.approx(h, abs=1e-6)


@pytest.mark.parametrize("heading_deg, yaw_deg", [(90, 0), (0, 90), (-90, 180), (180, 270), (45, 45),
                                                   (135, 315), (90 + 1e-12, 0)])
def test_heading_to_yaw(heading_deg, yaw_deg):
    yaw = float(geo.heading_enu_rad_to_yaw_deg(np.radians(heading_deg)))
    assert 0 <= yaw < 360
    assert yaw == pytest.approx(yaw_deg, abs=1e-9)
    h = geo.yaw_deg_to_heading_enu_rad(yaw)
    assert np.cos(h) == pytest.approx(np.cos(np.radians(heading_deg)), abs=1e-9)
    assert np.sin(h) == pytest.approx(np.sin(np.radians(heading_deg)), abs=1e-9)


# --------------------------------------------------------------------------- horizontal_distance_m


def test_distance_matches_vincentys_published_example():
    # Flinders Peak -> Buninyong, Vincenty (1975): 54 972.271 m on the WGS84/GRS80 ellipsoid
    d = geo.horizontal_distance_m(-37.95103342, 144.42486789, -37.65282114, 143.92649554)
    assert d == pytest.approx(54972.271, abs=1e-3)


def _meridian_arc_m(lat1_deg: float, lat2_deg: float) -> float:
    """Arc length along a meridian (a geodesic): the integral of the meridian radius of curvature."""
    phi = np.radians(np.linspace(lat1_deg, lat2_deg, 2001))
    m = geo.WGS84_A_M * (1 - geo.WGS84_E2) / (1 - geo.WGS84_E2 * np.sin(phi) ** 2) ** 1.5
    h = (phi[-1] - phi[0]) / (len(phi) - 1)
    return float(abs(h / 3 * (m[0] + m[-1] + 4 * m[1:-1:2].sum() + 2 * m[2:-1:2].sum())))


@settings(max_examples=60, deadline=None)
@given(lat1=st.floats(-89.0, 89.0), dlat=st.floats(-0.5, 0.5), lon=st.floats(-180.0, 180.0))
def test_distance_along_a_meridian_is_the_meridian_arc(lat1, dlat, lon):
    lat2 = max(-89.9, min(89.9, lat1 + dlat))
    assert geo.horizontal_distance_m(lat1, lon, lat2, lon) == pytest.approx(_meridian_arc_m(lat1, lat2), abs=1e-4)


@pytest.mark.parametrize("dlon_deg", [1e-6, 0.01, 1.0, 90.0, 170.0])
def test_distance_along_the_equator_is_a_times_the_angle(dlon_deg):
    expected = geo.WGS84_A_M * np.radians(dlon_deg)
    assert geo.horizontal_distance_m(0.0, 10.0, 0.0, 10.0 + dlon_deg) == pytest.approx(expected, abs=1e-4)


@settings(max_examples=60, deadline=None)
@given(lat0=st.floats(-80, 80), lon0=st.floats(-180, 180), dx=st.floats(-2000, 2000), dy=st.floats(-2000, 2000))
def test_distance_at_deployment_scale_is_the_tangent_plane_distance(lat0, lon0, dx, dy):
    origin = GeoOrigin(lat0, lon0, 0.0)
    lat, lon = geo.from_enu_ground(origin, [[dx, dy]])
    d = geo.horizontal_distance_m(lat0, lon0, float(lat[0]), float(lon[0]))
    assert d == pytest.approx(float(np.hypot(dx, dy)), abs=1e-3)          # 2 km: within a millimetre
    assert geo.horizontal_distance_m(float(lat[0]), float(lon[0]), lat0, lon0) == pytest.approx(d, abs=1e-6)


def test_distance_edge_cases():
    assert geo.horizontal_distance_m(33.64, -117.845, 33.64, -117.845) == 0.0
    across = geo.horizontal_distance_m(10.0, 179.99999, 10.0, -179.99999)   # the antimeridian
    assert across == pytest.approx(2e-5 * 111319.49 * np.cos(np.radians(10.0)), rel=1e-2)
    # nearly antipodal (Vincenty does not converge): the mean-sphere great circle, within 0.5 % of the
    # geodesic (GeographicLib: 20003931.46 m and 19936288.579 m)
    assert geo.horizontal_distance_m(0.0, 0.0, 0.0, 180.0) == pytest.approx(20003931.46, rel=5e-3)
    assert geo.horizontal_distance_m(0.0, 0.0, 0.5, 179.7) == pytest.approx(19936288.579, rel=5e-3)  # Karney
