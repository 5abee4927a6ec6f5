"""Acoustic cardioid model: footprint shape, QoS values, polygon accuracy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy import integrate

from sensors import AcousticModel


def exact_area(d_min, d_max):
    """Area of {d_min <= r <= d_max (1 + cos phi) / 2} by quadrature."""
    def radial(phi):
        outer = d_max * 0.5 * (1 + math.cos(phi))
        return 0.5 * max(outer * outer - d_min * d_min, 0.0)
    return integrate.quad(radial, -math.pi, math.pi, limit=200, points=[0.0])[0]


def test_gain_is_cardioid():
    g = AcousticModel.gain(np.radians([0, 60, 90, 120, 180, -90]))
    assert np.allclose(g, [1.0, 0.75, 0.5, 0.25, 0.0, 0.5])


@pytest.mark.parametrize("d_min,d_max", [(0.0, 50.0), (5.0, 100.0), (40.0, 60.0), (1.0, 1.5)])
def test_polygon_area_converges_to_the_clipped_cardioid(d_min, d_max):
    want = exact_area(d_min, d_max)
    errors = []
    for m in (16, 64, 256, 1024):
        a = AcousticModel(min_range_m=d_min, max_range_m=d_max, arc_segments=m)
        errors.append(abs(a.area_m2 - want) / want)
    assert errors[-1] < 1e-4
    assert all(e2 < e1 for e1, e2 in zip(errors, errors[1:])), errors


@pytest.mark.parametrize("d_min,d_max", [(5.0, 100.0), (0.0, 30.0), (20.0, 25.0)])
def test_footprint_edges_lie_on_cardioid_and_inner_circle(d_min, d_max):
    a = AcousticModel(min_range_m=d_min, max_range_m=d_max, arc_segments=64)
    poly = a.footprint_body_m()
    r = np.hypot(poly[:, 0], poly[:, 1])
    phi = np.arctan2(poly[:, 1], poly[:, 0])
    on_outer = np.isclose(r, d_max * 0.5 * (1 + np.cos(phi)), rtol=1e-9, atol=1e-9)
    on_inner = np.isclose(r, d_min, rtol=1e-9, atol=1e-9)
    assert np.all(on_outer | on_inner)
    half = math.acos(2 * d_min / d_max - 1)
    assert a.half_angle_rad == pytest.approx(half)
    assert np.all(np.abs(phi[r > 0]) <= half + 1e-9)
    assert poly[:, 0].max() == pytest.approx(d_max)          # the front tip at bearing 0


def test_qos_values_along_known_rays():
    a = AcousticModel(min_range_m=10, max_range_m=110, arc_segments=256)
    pts = np.array([[10.0, 0.0], [60.0, 0.0], [109.0, 0.0],
                    [0.0, 20.0], [0.0, -20.0], [0.0, 50.0]])
    # (D_max G - r) / (D_max - D_min), G = 1 ahead, 0.5 abeam
    want = [1.0, 0.5, 0.01, (55 - 20) / 100, (55 - 20) / 100, (55 - 50) / 100]
    assert a.qos(pts) == pytest.approx(want, abs=1e-3)
    outside = np.array([[-11.0, 0.0], [5.0, 0.0], [111.0, 0.0], [0.0, 56.0], [-40.0, 1.0]])
    assert np.all(a.qos(outside) == 0) and not a.contains(outside).any()


def test_qos_falls_with_range_and_bearing():
    a = AcousticModel(min_range_m=5, max_range_m=100)
    r = np.linspace(6, 95, 30)
    assert np.all(np.diff(a.qos(np.column_stack([r, np.zeros_like(r)]))) < 0)
    phi = np.radians(np.linspace(0, 100, 30))     # r = 30 stays inside up to 113 deg
    ring = 30.0 * np.column_stack([np.cos(phi), np.sin(phi)])
    assert np.all(np.diff(a.qos(ring)) < 0)


def test_footprint_and_qos_are_mirror_symmetric(geom):
    a = AcousticModel(min_range_m=3, max_range_m=40, arc_segments=64)
    poly = a.footprint_body_m()
    mirrored = (poly * [1, -1])[::-1]
    assert any(np.allclose(np.roll(mirrored, k, axis=0), poly, atol=1e-9) for k in range(len(poly)))
    s = a.sample(2000, np.random.default_rng(8))
    assert np.allclose(a.qos(s), a.qos(s * [1, -1]))
    assert abs(s[:, 1].mean()) < 0.05 * 40, "seed 8"


def test_full_cardioid_without_minimum_range(geom):
    a = AcousticModel(min_range_m=0, max_range_m=20, arc_segments=64)
    poly = a.footprint_body_m()
    assert len(poly) == 64 and geom.is_simple(poly)
    assert np.allclose(poly[0], 0.0)                         # the cusp
    assert a.contains(np.array([[1.0, 0.0], [-0.01, 0.0]])).tolist() == [True, False]
    assert a.qos(np.array([[0.0, 0.0]]))[0] == 0.0


def test_contains_is_fast_path_linear_in_points():
    # the bearing-step test must agree with a brute-force polygon test on many points
    a = AcousticModel(min_range_m=7, max_range_m=70, arc_segments=512)
    from matplotlib.path import Path
    rng = np.random.default_rng(21)
    pts = rng.uniform([-30, -50], [75, 50], size=(50000, 2))
    ref = Path(a.footprint_body_m()).contains_points(pts)
    got = a.contains(pts)
    assert (ref != got).sum() <= 2, "seed 21"   # at most points on the boundary itself


def test_describe_and_notes():
    d = AcousticModel(min_range_m=5, max_range_m=100).describe()
    assert d["kind"] == "acoustic" and d["min_range_m"] == 5 and d["max_range_m"] == 100
    assert d["gimbal_pitch_deg"] is None and d["notes"] == []
    raised = AcousticModel(min_range_m=5, max_range_m=100, altitude_m=3)
    assert raised.altitude_m == 3.0 and "horizontal" in raised.notes[0]


@settings(max_examples=100, deadline=None, derandomize=True)
@given(d_max=st.floats(1.0, 5000.0), frac=st.floats(0.0, 0.98), m=st.integers(8, 300))
# sub-normal minimum ranges: the inner chords' 1/length overflowed (inf lengths, NaN normals)
@example(d_max=1.0, frac=2.2e-311, m=8)
@example(d_max=1.0, frac=2.2250738585e-313, m=8)
@example(d_max=5000.0, frac=1e-320, m=300)
def test_random_acoustic_footprints_are_simple_ccw(d_max, frac, m):
    a = AcousticModel(min_range_m=frac * d_max, max_range_m=d_max, arc_segments=m)
    poly = a.footprint_body_m()
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * (np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
    assert area > 0
    assert a.contains(poly).all()
    s = a.sample(100, np.random.default_rng(0))
    assert a.contains(s).all() and np.all(a.qos(s) > 0)
    assert np.hypot(s[:, 0], s[:, 1]).max() <= d_max * (1 + 1e-9)


@pytest.mark.parametrize("d_min", [2.2e-311, 5e-324, 2.2250738585072014e-308, 1e-300])
def test_tiny_and_subnormal_minimum_ranges_are_the_full_cardioid(d_min):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")                       # no overflow / invalid value
        tiny = AcousticModel(min_range_m=d_min, max_range_m=20, arc_segments=64)
        full = AcousticModel(min_range_m=0, max_range_m=20, arc_segments=64)
        for lines in (tiny._outer_lines, tiny._inner_lines):
            assert all(np.isfinite(v).all() for v in lines)
        assert tiny.area_m2 == pytest.approx(full.area_m2, rel=1e-12)
        pts = np.random.default_rng(5).uniform([-25, -25], [25, 25], size=(20000, 2))
        assert (tiny.contains(pts) != full.contains(pts)).sum() <= 2, "seed 5"
        assert np.allclose(tiny.qos(pts), full.qos(pts), atol=1e-12)
