"""Sensors over terrain (``sensors.terrain`` and the ``*_on_terrain`` methods), checked against
independent constructions written here: ray/plane intersections of the image corners, the
projected area of one pixel, a ridge between the camera and a target, 3-D acoustic ranges."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sensors import AcousticModel, CameraModel
from sensors.terrain import BodyTerrain, OnTerrain, terrain_under_pose

from .conftest import shoelace


def camera(**kw) -> CameraModel:
    base = dict(image_width_px=1920, image_height_px=1080, fx_px=1400.0, fy_px=1400.0,
                altitude_m=40.0, pitch_deg=-60.0)
    base.update(kw)
    return CameraModel(**base)


def plane(slope_deg: float, azimuth_deg: float, step_m: float = 2.0) -> BodyTerrain:
    """z = tan(slope) * (distance along the azimuth): the ground rises towards the azimuth."""
    g = math.tan(math.radians(slope_deg))
    a = math.radians(azimuth_deg)
    return BodyTerrain(lambda xy: g * (xy[:, 0] * math.cos(a) + xy[:, 1] * math.sin(a)), step_m)


def corners_on_plane(cam: CameraModel, slope_deg: float, azimuth_deg: float) -> np.ndarray:
    """Independent ray-cast: the image corners' rays from a rotation matrix (a nadir camera
    tilted about the body y axis), intersected in closed form with the inclined plane."""
    nadir = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]).T   # OpenCV axes
    a = -math.radians(cam.pitch_deg + 90.0)
    ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    rot = ry @ nadir
    kinv = np.linalg.inv(np.array([[cam.fx_px, 0, cam.cx_px], [0, cam.fy_px, cam.cy_px], [0, 0, 1.0]]))
    g = math.tan(math.radians(slope_deg))
    n = np.array([-g * math.cos(math.radians(azimuth_deg)), -g * math.sin(math.radians(azimuth_deg)), 1.0])
    eye = np.array([0.0, 0.0, cam.altitude_m])
    out = []
    w, h = cam.image_width_px, cam.image_height_px
    for u, v in [(w, h), (w, 0.0), (0.0, 0.0), (0.0, h)]:
        d = rot @ (kinv @ np.array([u, v, 1.0]))
        t = -(eye @ n) / (d @ n)
        assert t > 0
        out.append((eye + t * d)[:2])
    return np.array(out)


# --------------------------------------------------------------------------- flat terrain


@settings(max_examples=25, deadline=None)
@given(pitch=st.floats(-90.0, -25.0), alt=st.floats(8.0, 120.0), max_range=st.sampled_from([None, 1.6]))
def test_on_flat_terrain_the_camera_is_the_flat_camera(pitch, alt, max_range):
    cam0 = camera(pitch_deg=pitch, altitude_m=alt)
    kw = {} if max_range is None else {"max_range_m": max_range * cam0.far_edge_m}
    cam = camera(pitch_deg=pitch, altitude_m=alt, **kw) if max_range is None or \
        max_range * cam0.far_edge_m > cam0.near_edge_m else cam0
    flat = BodyTerrain.flat(2.0)
    poly = cam.footprint_body_m()
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    rng = np.random.default_rng(7)
    pts = lo - 0.1 * (hi - lo) + rng.random((3000, 2)) * 1.2 * (hi - lo)
    assert np.allclose(cam.qos_on_terrain(pts, flat), cam.qos(pts), atol=1e-9)
    inside = cam.contains(pts)
    assert np.array_equal(cam.contains_on_terrain(pts, flat), inside)
    assert inside.any() and not inside.all()
    assert shoelace(cam.footprint_on_terrain(flat)) == pytest.approx(shoelace(poly), rel=1e-4)


def test_on_flat_terrain_the_acoustic_receiver_on_the_ground_is_the_flat_one():
    ac = AcousticModel(min_range_m=5.0, max_range_m=50.0)
    flat = BodyTerrain.flat(1.0)
    pts = np.random.default_rng(3).uniform(-55, 55, (4000, 2))
    r = np.hypot(*pts.T)
    away = (np.abs(r - 5.0) > 0.5) & (np.abs(r - 50.0 * ac.gain(np.arctan2(pts[:, 1], pts[:, 0]))) > 0.5)
    assert np.allclose(ac.qos_on_terrain(pts[away], flat), ac.qos(pts[away]), atol=1e-12)
    assert shoelace(ac.footprint_on_terrain(flat)) == pytest.approx(shoelace(ac.footprint_body_m()), rel=1e-3)


# --------------------------------------------------------------------------- slopes


@pytest.mark.parametrize("pitch", [-90.0, -60.0, -45.0])
@pytest.mark.parametrize("azimuth", [0.0, 45.0, 90.0, 180.0, 270.0])
def test_footprint_on_a_20_degree_slope_matches_an_independent_ray_cast(pitch, azimuth):
    cam = camera(pitch_deg=pitch)
    ref = corners_on_plane(cam, 20.0, azimuth)
    eye = np.array([0.0, 0.0, cam.altitude_m])
    slant = np.linalg.norm(np.column_stack([ref, plane(20.0, azimuth).height(ref)]) - eye, axis=1)
    got = cam.footprint_on_terrain(plane(20.0, azimuth))
    area, want = shoelace(got), shoelace(ref)
    if slant.max() > cam.terrain_reach_m():
        # the image reaches past the range cap (pitch -45 facing downhill): cut there
        reach = np.linalg.norm(np.column_stack([got, plane(20.0, azimuth).height(got)]) - eye, axis=1)
        assert reach.max() <= cam.terrain_reach_m() * (1 + 1e-6) and area < want
        return
    assert want > 0 and area == pytest.approx(want, rel=0.02), (area, want)
    # the slope changes the footprint: a slope rising away from the camera shrinks it,
    # one falling away stretches it (here, pitch -45 facing downhill leaves the range cap)
    flat = shoelace(cam.footprint_body_m())
    if azimuth == 0.0 and pitch > -90.0:
        assert area < 0.9 * flat
    if azimuth == 180.0 and pitch > -90.0:
        assert area > 1.1 * flat


def test_gsd_is_the_square_root_of_the_pixels_ground_area_on_the_slope():
    cam = camera(pitch_deg=-50.0)
    ground = plane(20.0, 30.0)
    kinv_dirs = cam._ray_dirs                       # noqa: SLF001 - only to aim at a pixel
    eye = np.array([0.0, 0.0, cam.altitude_m])
    for u, v in [(960.0, 900.0), (300.0, 700.0), (1700.0, 400.0)]:
        quad = []
        for du, dv in [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)]:
            d = kinv_dirs(np.array([u + du]), np.array([v + dv]))[0]
            # independent: intersect with the plane in closed form
            g = math.tan(math.radians(20.0))
            n = np.array([-g * math.cos(math.radians(30.0)), -g * math.sin(math.radians(30.0)), 1.0])
            quad.append(eye + (-(eye @ n) / (d @ n)) * d)
        quad = np.array(quad)
        area = 0.5 * np.linalg.norm(np.cross(quad[2] - quad[0], quad[3] - quad[1]))
        centre = quad.mean(axis=0)[:2]
        gsd = cam.gsd_on_terrain(centre[None, :], ground)[0]
        assert gsd == pytest.approx(math.sqrt(area), rel=0.01)


def test_a_slope_facing_the_camera_is_seen_better_than_flat_ground_at_the_same_place():
    cam = camera(pitch_deg=-35.0, altitude_m=30.0)
    pts = np.array([[30.0, 0.0], [45.0, 3.0], [55.0, -4.0]])
    up = plane(15.0, 0.0)                           # rising ahead: faces the camera
    assert np.all(cam.qos_on_terrain(pts, up) > cam.qos_on_terrain(pts, BodyTerrain.flat()))


# --------------------------------------------------------------------------- occlusion


def ridge(height_m: float, at_x_m: float, width_m: float = 6.0) -> BodyTerrain:
    """Flat ground with a ridge across the look direction at x = at_x_m."""
    return BodyTerrain(lambda xy: height_m * np.exp(-0.5 * ((xy[:, 0] - at_x_m) / width_m) ** 2), 1.0)


def test_a_target_behind_a_ridge_is_not_seen_and_one_in_front_is():
    cam = camera(pitch_deg=-30.0, altitude_m=20.0)
    front, behind = np.array([[22.0, 0.0]]), np.array([[75.0, 0.0]])
    low = ridge(0.0, 50.0)
    high = ridge(25.0, 50.0)                        # above the line of sight from 20 m to x = 75
    assert cam.qos_on_terrain(behind, low)[0] > 0.0
    assert cam.qos_on_terrain(behind, high)[0] == 0.0
    assert not cam.contains_on_terrain(behind, high)[0]
    assert cam.qos_on_terrain(front, high)[0] == pytest.approx(cam.qos_on_terrain(front, low)[0], rel=1e-3)
    # the line of sight itself, against a hand-made one
    eye = np.array([0.0, 0.0, 20.0])
    assert high.visible(eye, np.array([[22.0, 0.0, 0.0]]))[0]
    assert not high.visible(eye, np.array([[75.0, 0.0, 0.0]]))[0]


def test_a_ray_meets_the_ground_where_the_closed_form_says():
    g = plane(20.0, 0.0, step_m=1.0)
    eye = np.array([0.0, 0.0, 40.0])
    d = np.array([[1.0, 0.0, -0.5], [0.3, 0.2, -1.0]])
    hit = g.cast(eye, d, 500.0)
    n = np.array([-math.tan(math.radians(20.0)), 0.0, 1.0])
    for k in range(2):
        t = -(eye @ n) / (d[k] @ n)
        assert np.allclose(hit[k], eye + t * d[k], atol=5e-3)
    assert np.all(np.isnan(g.cast(eye, np.array([[1.0, 0.0, 0.2]]), 100.0)))     # looks up


# --------------------------------------------------------------------------- acoustic, placement


def test_acoustic_range_over_terrain_is_three_dimensional():
    ac = AcousticModel(min_range_m=2.0, max_range_m=60.0, altitude_m=0.0)
    plateau = BodyTerrain(lambda xy: np.where(xy[:, 0] > 10.0, 20.0, 0.0), 1.0)
    pts = np.array([[25.0, 0.0], [45.0, 10.0]])
    r3 = np.sqrt(np.sum(pts ** 2, axis=1) + 20.0 ** 2)
    phi = np.arctan2(pts[:, 1], pts[:, 0])
    want = (60.0 * ac.gain(phi) - r3) / (60.0 - 2.0)
    assert np.allclose(ac.qos_on_terrain(pts, plateau), want)
    # 57 m horizontally straight ahead: in range on flat ground, out of range 20 m up
    far = np.array([[57.0, 0.0]])
    assert ac.qos_on_terrain(far, BodyTerrain.flat())[0] > 0 and ac.qos_on_terrain(far, plateau)[0] == 0


class _Hill:
    resolution_m = 2.0

    def height_m(self, xy):
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return 30.0 * np.exp(-0.5 * np.sum((xy - (100.0, 0.0)) ** 2, axis=1) / 40.0 ** 2)


def test_terrain_under_a_pose_is_relative_to_the_ground_under_it_or_to_home():
    hill = _Hill()
    t = terrain_under_pose(hill, 100.0, 0.0, math.pi / 2, 15.0, "ground")
    assert t.height(np.array([[0.0, 0.0]]))[0] == pytest.approx(0.0)
    # body +x points north from the hill top: 40 m north is lower than the top
    assert t.height(np.array([[40.0, 0.0]]))[0] == pytest.approx(30.0 * math.exp(-0.5) - 30.0)
    home = terrain_under_pose(hill, 100.0, 0.0, 0.0, 45.0, "home")
    assert home.height(np.array([[0.0, 0.0]]))[0] == pytest.approx(30.0)
    assert terrain_under_pose(hill, 100.0, 0.0, 0.0, 15.0, "home") is None       # 15 m under the top


def test_on_terrain_samples_follow_the_qos_on_the_terrain():
    cam = camera(pitch_deg=-60.0, altitude_m=30.0)
    placed = OnTerrain(cam, plane(15.0, 90.0))
    s = placed.sample(20000, np.random.default_rng(5))
    assert np.mean(placed.contains(s)) > 0.97
    # the density is the QoS: more samples where it is higher (compare two halves by QoS)
    q = placed.qos(s)
    assert np.mean(q) > np.mean(placed.qos(np.random.default_rng(6).uniform(
        s.min(axis=0), s.max(axis=0), (20000, 2))))
    again = placed.sample(100, np.random.default_rng(5))
    assert np.array_equal(again, OnTerrain(cam, plane(15.0, 90.0)).sample(100, np.random.default_rng(5)))
    # a placement names its pose, so the matcher never merges two placements of one camera
    a = OnTerrain(cam, terrain_under_pose(_Hill(), 0.0, 0.0, 0.0, 30.0))
    b = OnTerrain(cam, terrain_under_pose(_Hill(), 50.0, 0.0, 0.0, 30.0))
    assert a.describe()["terrain"] != b.describe()["terrain"]
