"""DEM input (``planning.terrain``): GeoTIFFs in any CRS, SRTM .hgt tiles and folders, the
vertical datum, the plan's ENU grid, and the one-line errors for bad inputs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from missionplan import geo
from missionplan.errors import InputError
from missionplan.planning.terrain import SRTM_VOID, climb_first_needed, leg_clearance_m, open_dem
from missionplan.types import GeoOrigin

rasterio = pytest.importorskip("rasterio")
pyproj = pytest.importorskip("pyproj")

REPO = Path(__file__).resolve().parents[2]
ORIGIN = GeoOrigin(33.6590, -117.8495, 0.0)


def hill_amsl(xy):
    """The test ground: 500 m with a 40 m hill at (100, 50) m ENU of ORIGIN, sigma 60 m."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    return 500.0 + 40.0 * np.exp(-0.5 * np.sum((xy - (100.0, 50.0)) ** 2, axis=1) / 60.0 ** 2)


def write_geotiff(path, *, crs="EPSG:32611", spacing=5.0, half=600.0, nodata=None, holes=(),
                  unit=None, scale=1.0, dtype="float32"):
    """The test ground sampled in ``crs`` around ORIGIN (pixel centres), as a GeoTIFF."""
    from rasterio.transform import from_origin

    where = crs or "EPSG:4326"                      # no CRS: the numbers of a geographic grid
    to = pyproj.Transformer.from_crs("EPSG:4326", where, always_xy=True)
    back = pyproj.Transformer.from_crs(where, "EPSG:4326", always_xy=True)
    x0, y0 = to.transform(ORIGIN.lon_deg, ORIGIN.lat_deg)
    geographic = pyproj.CRS(where).is_geographic
    s = spacing / 111_000.0 if geographic else spacing
    h = half / 111_000.0 if geographic else half
    n = int(2 * h / s) + 1
    west, north = x0 - h - s / 2, y0 + h + s / 2
    cols = west + s * (np.arange(n) + 0.5)
    rows = north - s * (np.arange(n) + 0.5)
    gx, gy = np.meshgrid(cols, rows)
    lon, lat = back.transform(gx.ravel(), gy.ravel())
    z = (hill_amsl(geo.to_enu_xy(ORIGIN, lat, lon)) / scale).reshape(n, n)
    for r0, r1, c0, c1 in holes:
        z[r0:r1, c0:c1] = nodata
    kw = {} if crs is None else {"crs": crs}
    with rasterio.Env(GTIFF_REPORT_COMPD_CS=True):
        with rasterio.open(path, "w", driver="GTiff", width=n, height=n, count=1, dtype=dtype,
                           transform=from_origin(west, north, s, s), nodata=nodata, **kw) as ds:
            ds.write(z.astype(dtype), 1)
            if unit:
                ds.set_band_unit(1, unit)
    return path


def sample_points(n=200, seed=0):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-400, 400, (n, 2))
    lat, lon = geo.from_enu_ground(ORIGIN, xy)
    return xy, lat, lon


@pytest.mark.parametrize("crs,spacing", [("EPSG:32611", 5.0), ("EPSG:4326", 5.0), ("EPSG:3857", 4.0)])
def test_a_geotiff_in_any_crs_gives_the_heights_at_lat_lon(tmp_path, crs, spacing):
    dem = open_dem(write_geotiff(tmp_path / "dem.tif", crs=crs, spacing=spacing))
    xy, lat, lon = sample_points()
    got = dem.height_amsl_m(lat, lon)
    assert np.max(np.abs(got - hill_amsl(xy))) < 0.25            # bilinear on a 4-5 m grid
    assert "EGM96" in dem.vertical and "assumed" in dem.vertical
    assert dem.info.resolution_m == pytest.approx(spacing, rel=0.25)


def test_the_plan_grid_is_the_dem_relative_to_the_origins_altitude(tmp_path):
    dem = open_dem(write_geotiff(tmp_path / "dem.tif"))
    origin = GeoOrigin(ORIGIN.lat_deg, ORIGIN.lon_deg, float(dem.height_amsl_m(ORIGIN.lat_deg, ORIGIN.lon_deg)[0]))
    g = dem.ground(origin, (-300, -300), (300, 300), margin_m=50.0)
    xy, _, _ = sample_points(300)
    inside = np.all(np.abs(xy) <= 340, axis=1)
    assert np.max(np.abs(g.amsl_m(xy[inside]) - hill_amsl(xy[inside]))) < 0.3
    assert np.all(np.isnan(g.height_m(np.array([[1000.0, 0.0]]))))
    assert g.height_m(np.zeros((1, 2)))[0] == pytest.approx(0.0, abs=0.05)


def test_band_units_in_feet_are_converted(tmp_path):
    dem = open_dem(write_geotiff(tmp_path / "ft.tif", unit="ft", scale=0.3048))
    xy, lat, lon = sample_points(50)
    assert np.max(np.abs(dem.height_amsl_m(lat, lon) - hill_amsl(xy))) < 0.3
    assert "feet" in dem.vertical


def test_a_compound_crs_with_egm96_heights_is_used_as_declared(tmp_path):
    dem = open_dem(write_geotiff(tmp_path / "c.tif", crs="EPSG:4326+5773"))
    assert "as declared" in dem.vertical and "EGM96" in dem.vertical
    xy, lat, lon = sample_points(50)
    assert np.max(np.abs(dem.height_amsl_m(lat, lon) - hill_amsl(xy))) < 0.3


def test_ellipsoidal_heights_need_a_geoid_grid_or_are_refused_in_one_line(tmp_path):
    from pyproj.transformer import TransformerGroup

    path = write_geotiff(tmp_path / "e.tif", crs="EPSG:4979")
    if TransformerGroup("EPSG:4979", "EPSG:4326+5773").best_available:
        dem = open_dem(path)          # PROJ has the grid here: converted, off by the geoid height
        assert "converted" in dem.vertical
        return
    with pytest.raises(InputError) as exc:
        open_dem(path)
    msg = str(exc.value)
    assert str(path) in msg and "EGM96" in msg and "\n" not in msg


def write_hgt(folder: Path, name: str, n: int = 1201, *, void_at=None) -> Path:
    """An SRTM tile: big-endian int16, row 0 the northern edge; heights = 100 + row + 2 col."""
    r, c = np.mgrid[0:n, 0:n]
    z = (100 + r + 2 * c).astype(">i2")
    if void_at is not None:
        z[void_at] = SRTM_VOID
    path = folder / name
    z.tofile(path)
    return path


def test_srtm_tiles_in_a_folder(tmp_path):
    write_hgt(tmp_path, "N33W118.hgt", void_at=(600, 600))
    write_hgt(tmp_path, "N33W119.hgt")
    dem = open_dem(tmp_path)
    assert dem.info.tiles == 2 and dem.kind == "srtm"
    step = 1.0 / 1200
    # the point of row r, col c of N33W118 is at lat 34 - r step, lon -118 + c step
    lat, lon = 34.0 - 100 * step, -118.0 + 250 * step
    assert dem.height_amsl_m(lat, lon)[0] == pytest.approx(100 + 100 + 500)
    # half way between columns: bilinear
    assert dem.height_amsl_m(lat, lon + step / 2)[0] == pytest.approx(100 + 100 + 501)
    # the western tile covers west of -118
    assert dem.height_amsl_m(33.5, -118.5)[0] == pytest.approx(100 + 600 + 2 * 600)
    # next to a void: no data
    assert np.isnan(dem.height_amsl_m(34.0 - 600 * step, -118.0 + 600 * step)[0])
    assert np.isnan(dem.height_amsl_m(40.0, -118.5)[0])
    assert "SRTM" in dem.vertical


def _text_file(p):
    (p / "notes.txt").write_text("hello")
    return p / "notes.txt"


def _short_tile(p):
    (p / "N33W118.hgt").write_bytes(b"\0" * 1000)
    return p / "N33W118.hgt"


def _empty_folder(p):
    (p / "empty").mkdir()
    return p / "empty"


@pytest.mark.parametrize("make,needle", [
    (_text_file, "not a DEM"),
    (lambda p: write_geotiff(p / "nocrs.tif", crs=None), "no coordinate reference system"),
    (_short_tile, "not an SRTM tile (1000 bytes"),
    (lambda p: write_hgt(p, "tile.hgt"), "not an SRTM tile name"),
    (_empty_folder, "no SRTM .hgt tiles"),
    (lambda p: p / "missing.tif", "no such file"),
])
def test_bad_dem_inputs_give_one_line_errors(tmp_path, make, needle):
    path = make(tmp_path)
    with pytest.raises(InputError) as exc:
        open_dem(path)
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg and str(path) in msg


def test_an_rgb_image_is_not_a_dem(tmp_path):
    from rasterio.transform import from_origin

    path = tmp_path / "photo.tif"
    with rasterio.open(path, "w", driver="GTiff", width=8, height=8, count=3, dtype="uint8",
                       crs="EPSG:4326", transform=from_origin(-118, 34, 0.01, 0.01), photometric="RGB") as ds:
        ds.write(np.zeros((3, 8, 8), dtype="uint8"))
    with pytest.raises(InputError, match="not a DEM .an image with 3 band"):
        open_dem(path)


def test_the_cli_says_what_is_wrong_with_the_dem_in_one_line_and_exits_2(tmp_path):
    from missionplan.demo import write_demo_targets

    bad = tmp_path / "nocrs.tif"
    write_geotiff(bad, crs=None)
    write_demo_targets(tmp_path / "geo.csv")
    r = subprocess.run([sys.executable, "-m", "missionplan.cli", "plan", "--targets", str(tmp_path / "geo.csv"),
                        "--terrain", str(bad), "--out", str(tmp_path / "out"), "--no-log"],
                       capture_output=True, text=True,
                       env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("missionplan: error: ") and "no coordinate reference" in lines[0]


# --------------------------------------------------------------------------- transit legs


class _Ridge:
    """Flat ground with a 50 m ridge across x = 100 (1 m grid)."""

    resolution_m = 1.0

    def height_m(self, xy):
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return 50.0 * np.exp(-0.5 * ((xy[:, 0] - 100.0) / 10.0) ** 2)


def test_leg_clearance_and_the_climb_first_over_a_ridge():
    g = _Ridge()
    assert leg_clearance_m(g, (0, 0), 30.0, (200, 0), 30.0) == pytest.approx(-20.0, abs=0.01)
    # no climb when the straight leg clears already
    assert climb_first_needed(g, (0, 0), (200, 0), 80.0, start_alt_m=80.0, margin_m=10.0) == 80.0
    a = climb_first_needed(g, (0, 0), (200, 0), 30.0, start_alt_m=30.0, margin_m=10.0)
    # the leg from (0, a) to (200, 30) passes the ridge top (x = 100) at (a + 30) / 2 >= 60
    assert a == pytest.approx(90.0, abs=0.5)
    assert leg_clearance_m(g, (0, 0), a, (200, 0), 30.0) == pytest.approx(10.0, abs=0.05)
