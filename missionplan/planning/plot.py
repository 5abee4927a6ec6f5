"""The plan picture (like the paper's Fig. 9/10): targets coloured by cluster, each deployed
footprint with its QoS samples at its pose, the vehicle position and a heading arrow.
Drawn in the local ENU frame (metres east/north of the plan origin). Over a DEM the ground is
shaded underneath (hill-shade with height colours and 10 m contours, heights AMSL) and the
footprints and samples are the ones on the terrain.

``PictureWorker`` draws it in a process of its own: forked by the CLI before the planning
imports, it imports matplotlib while the plan is computed and renders while the other outputs
are written (matplotlib's import and the drawing are about half of a demo plan's time). This
module imports neither numpy nor matplotlib at its top, so the fork happens before either.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable


def _matplotlib():
    # A Figure on the Agg canvas, not pyplot: no global backend switch, no figure registry (so
    # it can render in a thread or a worker process), and pyplot's import is not paid.
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon

    return colormaps, FigureCanvasAgg, Figure, Polygon


def _draw_airspace(ax, result) -> None:
    """Zones (exclusion filled red, inclusion outlined green, the region's edge dotted), rally
    points and the transit paths."""
    import numpy as np
    from matplotlib.patches import Polygon

    world = getattr(result, "world", None)
    zones = getattr(getattr(world, "airspace", None), "zones", ())
    for g in zones:
        xy = np.asarray(g.shape.exterior.coords)
        if g.zone.kind == "exclusion":
            ax.add_patch(Polygon(xy, closed=True, facecolor="tab:red", alpha=0.25, edgecolor="tab:red",
                                 linewidth=1.0))
        else:
            ax.add_patch(Polygon(xy, closed=True, fill=False, edgecolor="tab:green", linewidth=1.5))
        c = xy.mean(axis=0) if g.centre is None else g.centre
        ax.text(c[0], c[1], g.zone.name, fontsize=7, color="darkred" if g.zone.kind == "exclusion"
                else "darkgreen", ha="center", va="center")
    region = getattr(getattr(world, "airspace", None), "region", None)
    if zones and region is not None:
        for ring in [region.exterior, *region.interiors]:
            xy = np.asarray(ring.coords)
            ax.plot(xy[:, 0], xy[:, 1], linestyle=":", color="grey", linewidth=0.8)
    for xy, r in zip(getattr(getattr(world, "airspace", None), "rally_enu_m", ()),
                     getattr(result.deployment.airspace, "rally", ()) or ()):
        ax.plot([xy[0]], [xy[1]], marker="*", color="tab:green", markersize=11)
        ax.text(xy[0], xy[1], f"  rally {r.name}", fontsize=7, color="darkgreen", va="top")
    transit = result.deployment.transit
    for pose in result.deployment.poses:
        vt = transit.for_vehicle(pose.name) if transit is not None else None
        if vt is None:
            continue
        pts = np.array([vt.pad_enu_m] + [(w.x_enu_m, w.y_enu_m) for w in vt.outbound]
                       + [(pose.x_enu_m, pose.y_enu_m)])
        ax.plot(pts[:, 0], pts[:, 1], linestyle="--", color="dimgrey", linewidth=0.9)
        if len(pts) > 2:
            ax.plot(pts[1:-1, 0], pts[1:-1, 1], linestyle="none", marker=".", color="dimgrey")


def _shade(ax, ground, xy, origin_alt_m: float) -> None:
    """Hill-shade of the ground (light from the north-west) over the targets' area, coloured by
    height above the geoid, with 10 m contours and a colour bar."""
    import numpy as np
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import LightSource, Normalize

    lo, hi = xy.min(axis=0), xy.max(axis=0)
    pad = 0.15 * max(float(np.max(hi - lo)), 100.0)
    lo, hi = lo - pad, hi + pad
    n = 300
    gx, gy = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)
    mx, my = np.meshgrid(gx, gy)
    h = ground.height_m(np.column_stack([mx.ravel(), my.ravel()])).reshape(n, n) + origin_alt_m
    if not np.any(np.isfinite(h)):
        return
    filled = np.where(np.isfinite(h), h, np.nanmin(h))
    cmap = colormaps["terrain"]
    span = float(np.nanmax(h) - np.nanmin(h))
    vmin, vmax = float(np.nanmin(h)) - 0.3 * max(span, 1.0), float(np.nanmax(h)) + 0.1 * max(span, 1.0)
    rgb = LightSource(azdeg=315, altdeg=45).shade(filled, cmap=cmap, vert_exag=3.0, blend_mode="soft",
                                                  dx=(hi[0] - lo[0]) / n, dy=(hi[1] - lo[1]) / n,
                                                  vmin=vmin, vmax=vmax)
    ax.imshow(rgb, extent=(lo[0], hi[0], lo[1], hi[1]), origin="lower", alpha=0.55, zorder=0)
    if span >= 10.0:
        levels = np.arange(np.ceil(np.nanmin(h) / 10) * 10, np.nanmax(h) + 1e-9, 10.0)
        cs = ax.contour(gx, gy, filled, levels=levels, colors="saddlebrown", linewidths=0.5, alpha=0.6,
                        zorder=1)
        ax.clabel(cs, fmt="%.0f m", fontsize=6)
    ax.figure.colorbar(ScalarMappable(norm=Normalize(vmin, vmax), cmap=cmap), ax=ax, shrink=0.6, pad=0.01,
                       label="ground, m AMSL (EGM96)")


def render_plan(result, path: str | Path, *, max_samples: int = 400) -> Path:
    import numpy as np

    from .deployment import body_to_enu, placed_sensor

    colormaps, FigureCanvasAgg, Figure, Polygon = _matplotlib()

    xy = result.local.xy_enu_m
    labels = result.clusters.labels
    cmap = colormaps["tab10" if result.clusters.k <= 10 else "tab20"]
    fig = Figure(figsize=(9, 7.5), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ground = getattr(result, "ground", None)
    if ground is not None:
        _shade(ax, ground, xy, float(result.deployment.origin.alt_m))
    for j in range(result.clusters.k):
        pts = xy[labels == j]
        ax.scatter(pts[:, 0], pts[:, 1], s=6, color=cmap(j % cmap.N), alpha=0.75, linewidths=0,
                   label=f"cluster {j} ({len(pts)})" if result.clusters.k <= 12 else None)
    index_of = {v.name: i for i, v in enumerate(result.fleet.vehicles)}
    per_vehicle = {v["name"]: v.get("coverage", {}) for v in result.plan.get("vehicles", [])}
    span = float(np.ptp(xy, axis=0).max()) if len(xy) > 1 else 100.0
    for pose in result.deployment.poses:
        i = index_of[pose.name]
        sensor = placed_sensor(result.fleet.vehicles[i].sensor, pose, ground)
        heading, d = pose.heading_enu_rad, (pose.x_enu_m, pose.y_enu_m)
        body = sensor.footprint_body_m()
        if len(body) < 3:
            sensor = result.fleet.vehicles[i].sensor
            body = sensor.footprint_body_m()
        poly = body_to_enu(body, heading, d)
        ax.add_patch(Polygon(poly, closed=True, fill=False, edgecolor="black", linewidth=1.2))
        n = min(max_samples, int(np.sum(labels == pose.cluster)))
        rng = np.random.default_rng([result.seed, i, pose.cluster])
        samples = body_to_enu(sensor.sample(n, rng), heading, d)
        ax.scatter(samples[:, 0], samples[:, 1], s=3, color="tab:blue", alpha=0.35, linewidths=0)
        ax.plot([d[0]], [d[1]], marker="^", color="red", markersize=8)
        arrow = 0.06 * span
        ax.annotate("", xy=(d[0] + arrow * np.cos(heading), d[1] + arrow * np.sin(heading)), xytext=d,
                    arrowprops={"arrowstyle": "->", "color": "red", "linewidth": 1.6})
        det = per_vehicle.get(pose.name, {}).get("expected_detections")
        alt = f"{pose.agl_m:g} m AGL" if pose.agl_m is not None else f"{pose.alt_m:g} m"
        label = f"  {pose.name} ({alt}, {pose.yaw_deg:.0f}°"
        label += f", E[det] {det:.0f})" if det is not None else ")"
        ax.text(d[0], d[1], label, fontsize=8, color="darkred", va="bottom")
    _draw_airspace(ax, result)
    d = result.deployment
    title = (f"{len(xy)} target{'' if len(xy) == 1 else 's'}, K = {result.clusters.k}, {len(d.poses)} "
             f"vehicle{'' if len(d.poses) == 1 else 's'}, objective "
             f"{getattr(result, 'objective', 'emd')} — {100 * d.coverage_fraction:.1f}% inside a "
             f"footprint, {d.expected_detections:.0f} expected detections")
    if result.assignment.uncovered:
        title += "\nno drone on cluster " + ", ".join(str(j) for j in result.assignment.uncovered)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    if result.clusters.k <= 12:
        ax.legend(loc="best", fontsize=7, markerscale=2)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out)
    return out


# ---------------------------------------------------------------------- the worker process


def _warm_up() -> None:
    """Draw a throwaway picture of the same kinds of artists into memory: a process's first
    drawing loads fonts and fills matplotlib's caches (about 0.4 s of a demo picture's 0.7 s),
    which the worker does while the plan is still being computed."""
    import io

    colormaps, FigureCanvasAgg, Figure, Polygon = _matplotlib()
    fig = Figure(figsize=(9, 7.5), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.scatter([0.0, 1.0], [0.0, 1.0], s=6, color=colormaps["tab10"](0), alpha=0.75,
               linewidths=0, label="cluster 0 (2)")
    ax.add_patch(Polygon([[0, 0], [1, 0], [1, 1]], closed=True, fill=False, edgecolor="black"))
    ax.plot([0.5], [0.5], marker="^", color="red", markersize=8)
    ax.annotate("", xy=(1.0, 1.0), xytext=(0.5, 0.5),
                arrowprops={"arrowstyle": "->", "color": "red", "linewidth": 1.6})
    ax.text(0.5, 0.5, "  uav (15 m, 0°, E[det] 0)", fontsize=8, color="darkred", va="bottom")
    ax.set_title("warm-up — 0.0% inside a footprint", fontsize=10)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=7, markerscale=2)
    fig.tight_layout()
    fig.savefig(io.BytesIO(), format="png")


def _worker_main(conn: Any) -> None:
    """The picture process: import what drawing needs, then draw each (result, path) sent."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)       # Ctrl-C is the parent's to handle
    try:
        # what drawing a plan imports, ready before the plan comes
        from . import deployment  # noqa: F401
        _warm_up()
    except Exception:  # noqa: BLE001 - render_plan raises it again, where it is reported
        pass
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        result, path = job
        try:
            render_plan(result, path)
            reply: tuple = ("ok", None)
        except BaseException as exc:  # noqa: BLE001 - handed back to the parent as it is
            reply = ("error", exc)
        try:
            conn.send(reply)
        except Exception:  # noqa: BLE001 - an exception that does not pickle: its words
            conn.send(("error", RuntimeError(f"{type(reply[1]).__name__}: {reply[1]}")))


class PictureWorker:
    """plan.png drawn by a forked process (see the module doc). ``start()`` gives None where
    processes cannot be forked; ``draw(result)`` hands the plan over and returns the function
    ``write_outputs`` calls to put the finished picture at its path (drawing it here if the
    worker is gone)."""

    def __init__(self, process: Any, conn: Any):
        self._process = process
        self._conn = conn
        self._drew = False

    @classmethod
    def start(cls) -> "PictureWorker | None":
        import multiprocessing

        try:
            ctx = multiprocessing.get_context("fork")
            ours, theirs = ctx.Pipe()
            process = ctx.Process(target=_worker_main, args=(theirs,), name="missionplan-picture",
                                  daemon=True)
            process.start()
        except (ValueError, OSError):
            return None
        theirs.close()
        return cls(process, ours)

    def draw(self, result: Any) -> Callable[[Any, Path], None]:
        """Start drawing ``result``; the returned ``save(result, path)`` waits for it."""
        fd, tmp = tempfile.mkstemp(prefix="missionplan-", suffix=".png")
        os.close(fd)
        self._drew = True
        try:
            self._conn.send((result, tmp))
            sent = True
        except (OSError, ValueError):
            sent = False

        def save(result_: Any, path: Path) -> None:
            try:
                reply = self._reply() if sent else None
                if reply is None:                  # the worker is gone: draw it here
                    render_plan(result_, path)
                    return
                status, exc = reply
                if status != "ok":
                    raise exc
                shutil.move(tmp, path)
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)

        return save

    def _reply(self) -> tuple | None:
        try:
            return self._conn.recv()
        except (EOFError, OSError):
            return None

    def close(self) -> None:
        """End the process: at once when it never got a plan (the command failed before)."""
        if not self._drew:
            self._process.terminate()
        try:
            self._conn.send(None)
        except (OSError, ValueError):
            pass
        self._conn.close()
        self._process.join(timeout=5)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(timeout=5)

    def __enter__(self) -> "PictureWorker":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
