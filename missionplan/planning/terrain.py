"""The ground from a DEM: heights under the drones, their targets and their transit legs.

A DEM is a GeoTIFF in any CRS (read with rasterio, positions transformed with pyproj), an SRTM
``.hgt`` tile, or a folder of them (big-endian int16 grids of 1201 x 1201 (3") or 3601 x 3601
(1") points named after their south-west corner, e.g. ``N33W118.hgt``; -32768 is a void).
``open_dem`` reads what it needs lazily and checks what can be checked up front; every problem
is one ``InputError`` line naming the file.

**Vertical datum.** Heights are taken as metres above the EGM96 geoid, the "AMSL" of MAVLink
altitudes and of ArduPilot's terrain database. SRTM is EGM96; Copernicus GLO-30 is EGM2008
(within about a metre of EGM96 almost everywhere). A DEM whose CRS declares its vertical datum
(a compound CRS, or a 3-D CRS of ellipsoidal heights) is converted to EGM96 with pyproj, and
refused in one line when the PROJ grid that conversion needs is not installed (a "ballpark"
conversion would silently be off by tens of metres). A DEM without a vertical CRS is assumed
to be EGM96 already; its band unit (``ft``, ``US survey foot``) is honoured. ``Dem.vertical``
says which case applied; plan.json records it.

**The ground of a plan** (``Dem.ground``) is the DEM resampled once onto a regular grid in the
plan's local ENU frame (metres about ``GeoOrigin``, the tangent plane of ``missionplan.geo``),
at half the DEM's own resolution (at least 1 m, coarser where the area would need more than
``MAX_GRID_CELLS`` nodes), with heights relative to the origin's altitude: the
``world.Ground`` protocol, bilinear between nodes, NaN outside the DEM or over no-data. A
tangent-plane height differs from a height above the ellipsoid by d^2 / 2R (8 cm at 1 km), which
is neglected. The grid is plain numpy, cheap to sample millions of times (footprints, lines of
sight) and to pickle into the match workers.

**Transit legs.** ``leg_clearance_m`` is the least height of a straight 3-D leg above the ground
under it (``path_clearance_m`` of a polyline); ``climb_first_needed`` the altitude a vehicle must
climb to at its launch point so that the straight leg from there to its pose keeps ``margin_m``
above the ground; ``climb_for_path`` the same for a transit's path (pad, via points around the
zones at one altitude, then the pose): the terrain stage after ``planning.transit``.
"""

from __future__ import annotations

import hashlib
import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import geo
from ..errors import InfeasibleError, InputError
from ..types import GeoOrigin

VERTICAL_DATUM = "EGM96 geoid (MAVLink AMSL)"
MAX_GRID_CELLS = 4_000_000
MIN_SPACING_M = 1.0
DEFAULT_MARGIN_M = 250.0          # grid beyond the targets (footprints reach past them)
DEFAULT_CLEARANCE_M = 10.0        # transit legs keep at least this above the ground
SRTM_VOID = -32768
_HGT_NAME = re.compile(r"^([NS])(\d{2})([EW])(\d{3})$", re.IGNORECASE)
_FOOT_M = 0.3048
_US_FOOT_M = 1200.0 / 3937.0


def _fmt_path(path: Path | str) -> str:
    return str(path)


def _apply(t, u, v) -> tuple[np.ndarray, np.ndarray]:
    """An affine transform applied to arrays (its coefficients: any affine version)."""
    u, v = np.asarray(u, dtype=float), np.asarray(v, dtype=float)
    return t.a * u + t.b * v + t.c, t.d * u + t.e * v + t.f


# --------------------------------------------------------------------------- rasters


class _Raster:
    """One grid of heights: where it is (pyproj CRS + affine transform), how to read a window,
    and how its heights become EGM96 metres."""

    def __init__(self, path: str, *, width: int, height: int, transform, crs, nodata: float | None,
                 reader, unit_m: float = 1.0, vertical: Any = None, label: str = ""):
        from pyproj import Transformer

        self.path = path
        self.width, self.height = int(width), int(height)
        self.transform = transform            # affine.Affine: (col, row) -> (x, y) of pixel corners
        self.inverse = ~transform
        self.crs = crs                        # pyproj CRS of the horizontal coordinates
        self.nodata = nodata
        self.reader = reader                  # (row0, row1, col0, col1) -> float64 array
        self.unit_m = float(unit_m)
        self.vertical = vertical              # pyproj Transformer (x, y, z) -> (lon, lat, h EGM96) or None
        self.label = label
        self.to_raster = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
        self.to_wgs84 = Transformer.from_crs(crs, "EPSG:4326", always_xy=True)

    def bounds_wgs84(self) -> tuple[float, float, float, float]:
        """(lat_min, lat_max, lon_min, lon_max) of the pixel centres' hull (sampled edges)."""
        c = np.linspace(0.5, self.width - 0.5, 16)
        r = np.linspace(0.5, self.height - 0.5, 16)
        cols = np.concatenate([c, c, np.full(16, 0.5), np.full(16, self.width - 0.5)])
        rows = np.concatenate([np.full(16, 0.5), np.full(16, self.height - 0.5), r, r])
        x, y = _apply(self.transform, cols, rows)
        lon, lat = self.to_wgs84.transform(x, y)
        return float(np.min(lat)), float(np.max(lat)), float(np.min(lon)), float(np.max(lon))

    def resolution_m(self) -> float:
        """Pixel size in metres (the smaller side) near the raster's centre."""
        cx, cy = self.width / 2.0, self.height / 2.0
        x, y = _apply(self.transform, [cx, cx + 1, cx], [cy, cy, cy + 1])
        lon, lat = self.to_wgs84.transform(x, y)
        o = GeoOrigin(float(lat[0]), float(lon[0]), 0.0)
        xy = geo.to_enu_xy(o, lat, lon)
        return float(min(np.hypot(*(xy[1] - xy[0])), np.hypot(*(xy[2] - xy[0]))))

    def sample(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
        """Bilinear heights (EGM96 m) at points; NaN outside the raster or next to no-data."""
        lat = np.asarray(lat_deg, dtype=float).ravel()
        lon = np.asarray(lon_deg, dtype=float).ravel()
        out = np.full(lat.shape, np.nan)
        if lat.size == 0:
            return out
        x, y = self.to_raster.transform(lon, lat)
        col, row = _apply(self.inverse, x, y)
        fc, fr = np.asarray(col) - 0.5, np.asarray(row) - 0.5       # pixel-centre coordinates
        ok = np.isfinite(fc) & np.isfinite(fr) & (fc >= 0) & (fr >= 0) \
            & (fc <= self.width - 1) & (fr <= self.height - 1)
        if not ok.any():
            return out
        c0 = np.clip(np.floor(fc[ok]).astype(np.int64), 0, max(self.width - 2, 0))
        r0 = np.clip(np.floor(fr[ok]).astype(np.int64), 0, max(self.height - 2, 0))
        rlo, rhi = int(r0.min()), int(min(r0.max() + 2, self.height))
        clo, chi = int(c0.min()), int(min(c0.max() + 2, self.width))
        win = self.reader(rlo, rhi, clo, chi)
        if self.nodata is not None:
            win = np.where(win == self.nodata, np.nan, win)
        win = np.where(np.isfinite(win), win, np.nan)
        tc, tr = fc[ok] - c0, fr[ok] - r0
        r0l, c0l = r0 - rlo, c0 - clo
        r1l = np.minimum(r0l + 1, win.shape[0] - 1)
        c1l = np.minimum(c0l + 1, win.shape[1] - 1)
        h = ((1 - tr) * ((1 - tc) * win[r0l, c0l] + tc * win[r0l, c1l])
             + tr * ((1 - tc) * win[r1l, c0l] + tc * win[r1l, c1l]))
        h = h * self.unit_m
        if self.vertical is not None:
            fin = np.isfinite(h)
            if fin.any():
                xs, ys = np.asarray(x)[ok][fin], np.asarray(y)[ok][fin]
                _, _, hz = self.vertical.transform(xs, ys, h[fin])
                h[fin] = hz
        out[ok] = h
        return out


def _vertical_of(path: str, crs_wkt: str, band_unit: str | None):
    """(horizontal pyproj CRS, unit to metres, vertical Transformer or None, description)."""
    from pyproj import CRS
    from pyproj.transformer import TransformerGroup

    crs = CRS.from_wkt(crs_wkt)
    horizontal, vertical_crs = crs, None
    if crs.is_compound:
        subs = crs.sub_crs_list
        horizontal = subs[0]
        vertical_crs = subs[1] if len(subs) > 1 else None
    elif crs.is_geographic and len(crs.axis_info) == 3:
        horizontal = crs.geodetic_crs.to_2d() if hasattr(crs, "to_2d") else crs
        vertical_crs = crs                                 # ellipsoidal heights
    if vertical_crs is None:
        unit = (band_unit or "").strip().lower()
        if unit in ("", "m", "metre", "meter", "metres", "meters"):
            factor, said = 1.0, "metres"
        elif unit in ("ft", "foot", "feet", "international foot"):
            factor, said = _FOOT_M, "feet (converted to metres)"
        elif unit in ("us survey foot", "us-ft", "ftus", "us_survey_foot"):
            factor, said = _US_FOOT_M, "US survey feet (converted to metres)"
        else:
            raise InputError(f"{path}: height unit {band_unit!r} is not one this reader knows "
                             "(metres or feet)")
        return horizontal, factor, None, f"assumed {VERTICAL_DATUM}, {said} (no vertical CRS in the DEM)"
    name = vertical_crs.name
    datum = getattr(vertical_crs, "datum", None)
    if (not vertical_crs.is_geographic and datum is not None and "egm96" in datum.name.lower()
            and abs(vertical_crs.axis_info[0].unit_conversion_factor - 1.0) < 1e-12):
        return horizontal, 1.0, None, f"{name} ({VERTICAL_DATUM}), as declared"
    source = crs if crs.is_compound or vertical_crs is crs else CRS.from_wkt(crs_wkt)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")           # "best transformation is not available": said below
        group = TransformerGroup(source, "EPSG:4326+5773", always_xy=True)
    if not group.transformers or not group.best_available:
        missing = [op.name for op in group.unavailable_operations[:1]]
        grids = [g.short_name for op in group.unavailable_operations for g in getattr(op, "grids", [])
                 if not getattr(g, "available", True)]
        need = f"the PROJ grid {grids[0]}" if grids else (missing[0] if missing else "a transformation")
        raise InputError(f"{path}: heights are {name}; converting them to {VERTICAL_DATUM} needs {need}, "
                         "which is not installed (install the PROJ data, e.g. `projsync`, or convert "
                         "the DEM to EGM96 heights first)")
    transformer = group.transformers[0]
    # the conversion takes the horizontal coordinates of the raster's own CRS
    return horizontal, 1.0, transformer, f"{name}, converted to {VERTICAL_DATUM} with pyproj"


def _open_geotiff(path: Path) -> list[_Raster]:
    import rasterio
    from rasterio.errors import RasterioIOError

    text = _fmt_path(path)
    try:
        with rasterio.Env(GTIFF_REPORT_COMPD_CS=True):
            ds = rasterio.open(path)
    except RasterioIOError as exc:
        raise InputError(f"{text}: not a DEM (no raster format recognises it: "
                         f"{' '.join(str(exc).split())[:160]})") from exc
    if ds.count < 1:
        ds.close()
        raise InputError(f"{text}: not a DEM (the raster has no band)")
    interp = [str(c).lower() for c in ds.colorinterp]
    if ds.count >= 3 or any(c.endswith(("red", "green", "blue", "palette", "alpha")) for c in interp[:1]):
        ds.close()
        raise InputError(f"{text}: not a DEM (an image with {ds.count} band(s), "
                         f"{', '.join(c.rsplit('.', 1)[-1] for c in interp)}); give a one-band height grid")
    if ds.dtypes[0] in ("complex64", "complex128", "complex_int16"):
        ds.close()
        raise InputError(f"{text}: not a DEM (band 1 holds complex numbers)")
    if ds.crs is None:
        ds.close()
        raise InputError(f"{text}: the DEM has no coordinate reference system (CRS); give it one "
                         "(e.g. gdal_edit.py -a_srs EPSG:4326) so its heights can be placed")
    if ds.width < 2 or ds.height < 2:
        ds.close()
        raise InputError(f"{text}: not a DEM ({ds.width} x {ds.height} pixels; it needs at least 2 x 2)")
    horizontal, unit_m, vertical, said = _vertical_of(text, ds.crs.to_wkt(), (ds.units or (None,))[0])
    nodata = ds.nodata
    from rasterio.windows import Window

    def reader(r0, r1, c0, c1, _ds=ds):
        return _ds.read(1, window=Window(c0, r0, c1 - c0, r1 - r0), out_dtype="float64")

    raster = _Raster(text, width=ds.width, height=ds.height, transform=ds.transform, crs=horizontal,
                     nodata=nodata, reader=reader, unit_m=unit_m, vertical=vertical, label=said)
    raster._dataset = ds                  # kept open for its windows
    return [raster]


def _open_hgt(path: Path) -> _Raster:
    from affine import Affine
    from pyproj import CRS

    text = _fmt_path(path)
    m = _HGT_NAME.match(path.stem)
    if not m:
        raise InputError(f"{text}: not an SRTM tile name (expected e.g. N33W118.hgt: the tile's "
                         "south-west corner)")
    size = path.stat().st_size
    n = {1201 * 1201 * 2: 1201, 3601 * 3601 * 2: 3601}.get(size)
    if n is None:
        raise InputError(f"{text}: not an SRTM tile ({size} bytes; a .hgt tile is 1201 x 1201 or "
                         "3601 x 3601 big-endian int16 heights)")
    lat0 = int(m.group(2)) * (1 if m.group(1).upper() == "N" else -1)
    lon0 = int(m.group(4)) * (1 if m.group(3).upper() == "E" else -1)
    step = 1.0 / (n - 1)
    # row 0 is the northern edge; pixel centres fall on whole multiples of the step
    transform = Affine(step, 0.0, lon0 - step / 2.0, 0.0, -step, lat0 + 1 + step / 2.0)
    data = np.memmap(path, dtype=">i2", mode="r", shape=(n, n))

    def reader(r0, r1, c0, c1, _d=data):
        return np.asarray(_d[r0:r1, c0:c1], dtype=np.float64)

    return _Raster(text, width=n, height=n, transform=transform, crs=CRS.from_epsg(4326),
                   nodata=float(SRTM_VOID), reader=reader,
                   label=f"{VERTICAL_DATUM} (SRTM heights are EGM96), metres")


# --------------------------------------------------------------------------- the DEM


@dataclass(frozen=True)
class DemInfo:
    """What plan.json says about the DEM a plan used."""

    source: str
    kind: str                         # 'geotiff' | 'srtm'
    tiles: int
    crs: str
    resolution_m: float
    vertical: str
    sha256: str
    bounds_wgs84: tuple[float, float, float, float]      # lat_min, lat_max, lon_min, lon_max

    def to_dict(self) -> dict[str, Any]:
        return {"file": self.source, "kind": self.kind, "tiles": self.tiles, "crs": self.crs,
                "resolution_m": self.resolution_m, "vertical_datum": self.vertical,
                "sha256": self.sha256,
                "bounds_wgs84": dict(zip(("lat_min", "lat_max", "lon_min", "lon_max"), self.bounds_wgs84))}


class Dem:
    """Heights above the EGM96 geoid from one or more rasters (see the module doc)."""

    def __init__(self, source: str, kind: str, rasters: list[_Raster], sha256: str):
        self.source = source
        self.kind = kind
        self.rasters = rasters
        bounds = [r.bounds_wgs84() for r in rasters]
        self.info = DemInfo(source=source, kind=kind, tiles=len(rasters),
                            crs=rasters[0].crs.to_string() if len(rasters) == 1 else "EPSG:4326",
                            resolution_m=round(min(r.resolution_m() for r in rasters), 3),
                            vertical=rasters[0].label, sha256=sha256,
                            bounds_wgs84=(min(b[0] for b in bounds), max(b[1] for b in bounds),
                                          min(b[2] for b in bounds), max(b[3] for b in bounds)))

    @property
    def vertical(self) -> str:
        return self.info.vertical

    def height_amsl_m(self, lat_deg, lon_deg) -> np.ndarray:
        """(n,) heights above the EGM96 geoid; NaN where no raster covers a point or it is void."""
        lat = np.atleast_1d(np.asarray(lat_deg, dtype=float)).ravel()
        lon = np.atleast_1d(np.asarray(lon_deg, dtype=float)).ravel()
        out = np.full(lat.shape, np.nan)
        for r in self.rasters:
            todo = np.isnan(out)
            if not todo.any():
                break
            out[todo] = r.sample(lat[todo], lon[todo])
        return out

    def ground(self, origin: GeoOrigin, xy_min_m, xy_max_m, *, spacing_m: float | None = None,
               margin_m: float = DEFAULT_MARGIN_M) -> "DemGround":
        """This DEM resampled on an ENU grid about ``origin`` covering the box ``xy_min_m`` ..
        ``xy_max_m`` (plus ``margin_m``); heights relative to ``origin.alt_m``."""
        lo = np.asarray(xy_min_m, dtype=float) - margin_m
        hi = np.asarray(xy_max_m, dtype=float) + margin_m
        # half the DEM's own spacing: bilinear of bilinear stays within centimetres of the DEM
        s = max(float(spacing_m or self.info.resolution_m / 2.0), MIN_SPACING_M)
        span = hi - lo
        while (span[0] / s + 2) * (span[1] / s + 2) > MAX_GRID_CELLS:
            s *= 1.25
        nx, ny = int(math.ceil(span[0] / s)) + 1, int(math.ceil(span[1] / s)) + 1
        xs = lo[0] + s * np.arange(nx)
        ys = lo[1] + s * np.arange(ny)
        gx, gy = np.meshgrid(xs, ys)
        lat, lon = geo.from_enu_ground(origin, np.column_stack([gx.ravel(), gy.ravel()]))
        h = self.height_amsl_m(lat, lon).reshape(ny, nx) - float(origin.alt_m)
        return DemGround(origin=origin, x0_m=float(xs[0]), y0_m=float(ys[0]), spacing_m=float(s),
                         heights_m=h, source=self.source, vertical=self.vertical, info=self.info)


def _sha256(paths: list[Path]) -> str:
    h = hashlib.sha256()
    for p in paths:
        with open(p, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def _need_raster_libraries(text: str) -> None:
    for name in ("rasterio", "pyproj"):
        try:
            __import__(name)
        except ImportError as exc:
            raise InputError(f"{text}: reading a DEM needs {name}, which is not installed "
                             "(pip install 'missionplan[terrain]')") from exc


def open_dem(path: str | Path) -> Dem:
    """A DEM from a GeoTIFF (any raster GDAL reads, with a CRS), an SRTM ``.hgt`` tile or a
    folder of ``.hgt`` tiles. InputError (one line naming the file) for anything else."""
    p = Path(path)
    text = _fmt_path(p)
    _need_raster_libraries(text)
    if not p.exists():
        raise InputError(f"{text}: no such file or folder (the DEM)")
    try:
        if p.is_dir():
            tiles = sorted(q for q in p.iterdir() if q.suffix.lower() == ".hgt" and q.is_file())
            if not tiles:
                raise InputError(f"{text}: no SRTM .hgt tiles in this folder (give a GeoTIFF, a .hgt tile "
                                 "or a folder of them)")
            rasters = [_open_hgt(t) for t in tiles]
            return Dem(text, "srtm", rasters, _sha256(tiles))
        if p.suffix.lower() == ".hgt":
            return Dem(text, "srtm", [_open_hgt(p)], _sha256([p]))
        return Dem(text, "geotiff", _open_geotiff(p), _sha256([p]))
    except PermissionError as exc:
        raise InputError(f"{text}: cannot read the DEM ({exc.strerror})") from exc
    except OSError as exc:
        raise InputError(f"{exc.filename or text}: cannot read the DEM ({exc.strerror or exc})") from exc


# --------------------------------------------------------------------------- the ground of a plan


@dataclass(frozen=True, eq=False)
class DemGround:
    """The ``world.Ground`` of a plan over a DEM: heights (m above ``origin.alt_m``) on an ENU
    grid, node ``[iy, ix]`` at ``(x0_m + ix * spacing_m, y0_m + iy * spacing_m)``; NaN marks
    no data. ``resolution_m`` is the DEM's resolution (what lines of sight step by)."""

    origin: GeoOrigin
    x0_m: float
    y0_m: float
    spacing_m: float
    heights_m: np.ndarray
    source: str = ""
    vertical: str = VERTICAL_DATUM
    info: DemInfo | None = field(default=None, repr=False)

    @property
    def resolution_m(self) -> float:
        """The scale the ground varies over: the DEM's own resolution (the grid is finer, so that
        its interpolation follows the DEM's); lines of sight and slopes step by it."""
        return max(self.info.resolution_m, self.spacing_m) if self.info is not None else self.spacing_m

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        ny, nx = self.heights_m.shape
        return (self.x0_m, self.y0_m, self.x0_m + (nx - 1) * self.spacing_m,
                self.y0_m + (ny - 1) * self.spacing_m)

    def height_m(self, xy_enu_m) -> np.ndarray:
        """(n,) bilinear heights above the origin's altitude; NaN outside the grid or no data."""
        xy = np.asarray(xy_enu_m, dtype=float).reshape(-1, 2)
        h = self.heights_m
        ny, nx = h.shape
        fx = (xy[:, 0] - self.x0_m) / self.spacing_m
        fy = (xy[:, 1] - self.y0_m) / self.spacing_m
        ok = (fx >= 0) & (fy >= 0) & (fx <= nx - 1) & (fy <= ny - 1)
        out = np.full(len(xy), np.nan)
        if not ok.any():
            return out
        fx, fy = fx[ok], fy[ok]
        ix = np.minimum(fx.astype(np.int64), nx - 2)
        iy = np.minimum(fy.astype(np.int64), ny - 2)
        tx, ty = fx - ix, fy - iy
        out[ok] = ((1 - ty) * ((1 - tx) * h[iy, ix] + tx * h[iy, ix + 1])
                   + ty * ((1 - tx) * h[iy + 1, ix] + tx * h[iy + 1, ix + 1]))
        return out

    def amsl_m(self, xy_enu_m) -> np.ndarray:
        """(n,) heights above the geoid (EGM96)."""
        return self.height_m(xy_enu_m) + float(self.origin.alt_m)

    def covers(self, xy_enu_m) -> np.ndarray:
        return np.isfinite(self.height_m(xy_enu_m))

    def describe(self) -> str:
        return (f"DEM {self.source} on a {self.spacing_m:.3g} m grid, heights above the "
                f"{VERTICAL_DATUM}")


def is_flat(ground: Any) -> bool:
    """True for the flat default ground (``world.FlatGround``) or None."""
    from .world import FlatGround

    return ground is None or isinstance(ground, FlatGround)


def check_covered(ground: DemGround, xy_enu_m, names, what: str) -> None:
    """InputError naming the first point (``names[k]``) the DEM does not cover or has no data at."""
    xy = np.asarray(xy_enu_m, dtype=float).reshape(-1, 2)
    h = ground.height_m(xy)
    bad = np.flatnonzero(~np.isfinite(h))
    if not bad.size:
        return
    k = int(bad[0])
    lat, lon = geo.from_enu_ground(ground.origin, xy[[k]])
    x0, y0, x1, y1 = ground.extent_m
    inside = x0 <= xy[k, 0] <= x1 and y0 <= xy[k, 1] <= y1
    raw = (ground.info is not None and inside)
    why = "is over no-data in the DEM" if raw and _inside_bounds(ground.info, lat[0], lon[0]) \
        else "is outside the DEM's coverage"
    more = f" ({bad.size - 1} more)" if bad.size > 1 else ""
    raise InputError(f"{ground.source}: {what} {names[k]} at {lat[0]:.6f}, {lon[0]:.6f} {why}{more}")


def _inside_bounds(info: DemInfo, lat: float, lon: float) -> bool:
    lat0, lat1, lon0, lon1 = info.bounds_wgs84
    return lat0 <= lat <= lat1 and lon0 <= lon <= lon1


# --------------------------------------------------------------------------- transit legs


def _leg_samples(ground, start_xy, end_xy) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(start_xy, dtype=float)
    b = np.asarray(end_xy, dtype=float)
    step = max(float(getattr(ground, "resolution_m", 5.0)) / 2.0, 0.5)
    n = max(2, int(math.ceil(float(np.hypot(*(b - a))) / step)) + 1)
    t = np.linspace(0.0, 1.0, n)
    return t, ground.height_m(a + t[:, None] * (b - a))


def leg_clearance_m(ground, start_xy, start_alt_m: float, end_xy, end_alt_m: float) -> float:
    """The least height (m) of the straight 3-D leg from ``start_xy`` at ``start_alt_m`` to
    ``end_xy`` at ``end_alt_m`` (altitudes above the origin) above the ground under it.
    InfeasibleError where the ground under the leg is unknown (outside the DEM)."""
    t, g = _leg_samples(ground, start_xy, end_xy)
    if not np.all(np.isfinite(g)):
        raise InfeasibleError(f"{getattr(ground, 'source', 'the DEM')}: the transit leg from "
                              f"{tuple(np.round(start_xy, 1))} to {tuple(np.round(end_xy, 1))} m crosses ground "
                              "outside the DEM's coverage")
    z = start_alt_m + t * (end_alt_m - start_alt_m)
    return float(np.min(z - g))


def climb_first_needed(ground, start_xy, end_xy, end_alt_m: float, *, start_alt_m: float = 0.0,
                       margin_m: float = DEFAULT_CLEARANCE_M) -> float:
    """The altitude (m above the origin) to climb to at ``start_xy`` before flying the straight
    leg to ``end_xy`` at ``end_alt_m`` so that the whole leg keeps ``margin_m`` above the ground:
    ``max(start_alt_m, max_t (g(t) + margin - t end_alt) / (1 - t))`` over the leg (the end point
    itself, where the vehicle stands at its own height above the ground, is not held to the
    margin). ``start_alt_m`` when the straight leg from there already clears."""
    t, g = _leg_samples(ground, start_xy, end_xy)
    if not np.all(np.isfinite(g)):
        raise InfeasibleError(f"{getattr(ground, 'source', 'the DEM')}: the transit leg to "
                              f"{tuple(np.round(end_xy, 1))} m crosses ground outside the DEM's coverage")
    inner = t < 1.0 - 1e-9
    need = (g[inner] + margin_m - t[inner] * end_alt_m) / (1.0 - t[inner])
    return float(max(start_alt_m, float(np.max(need)) if need.size else start_alt_m))


def path_clearance_m(ground, points_xy, alts_m) -> float:
    """The least height above the ground of the polyline through ``points_xy`` at ``alts_m``
    (m above the origin; linear along each leg)."""
    pts = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    alts = np.asarray(alts_m, dtype=float).reshape(-1)
    if len(pts) == 1:
        g = float(ground.height_m(pts)[0])
        return float(alts[0] - g)
    return min(leg_clearance_m(ground, pts[k], alts[k], pts[k + 1], alts[k + 1]) for k in range(len(pts) - 1))


def climb_for_path(ground, points_xy, end_xy, end_alt_m: float, *, start_alt_m: float,
                   margin_m: float = DEFAULT_CLEARANCE_M) -> float:
    """The transit altitude A (>= ``start_alt_m``, m above the origin) for a path that climbs to
    A at its first point, flies level at A through the others (a transit's pad and via points)
    and then straight down (or up) to ``end_xy`` at ``end_alt_m``, keeping ``margin_m`` above the
    ground everywhere (``climb_first_needed`` for the last leg)."""
    pts = [tuple(map(float, p)) for p in np.asarray(points_xy, dtype=float).reshape(-1, 2)]
    need = float(start_alt_m)
    for a, b in zip(pts[:-1], pts[1:]):
        _, g = _leg_samples(ground, a, b)
        if not np.all(np.isfinite(g)):
            raise InfeasibleError(f"{getattr(ground, 'source', 'the DEM')}: the transit leg from "
                                  f"{tuple(np.round(a, 1))} to {tuple(np.round(b, 1))} m crosses ground outside "
                                  "the DEM's coverage")
        need = max(need, float(np.max(g)) + margin_m)
    return climb_first_needed(ground, pts[-1], end_xy, end_alt_m, start_alt_m=need, margin_m=margin_m)
