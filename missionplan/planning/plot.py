"""The plan picture (like the paper's Fig. 9/10): targets coloured by cluster, each deployed
footprint with its QoS samples at its pose, the vehicle position and a heading arrow.
Drawn in the local ENU frame (metres east/north of the plan origin)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _draw_airspace(ax, result) -> None:
    """Zones (exclusion filled red, inclusion outlined green, the region's edge dotted), rally
    points and the transit paths."""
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


def render_plan(result, path: str | Path, *, max_samples: int = 400) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    from .deployment import body_to_enu

    xy = result.local.xy_enu_m
    labels = result.clusters.labels
    cmap = plt.get_cmap("tab10" if result.clusters.k <= 10 else "tab20")
    fig, ax = plt.subplots(figsize=(9, 7.5), dpi=110)
    for j in range(result.clusters.k):
        pts = xy[labels == j]
        ax.scatter(pts[:, 0], pts[:, 1], s=6, color=cmap(j % cmap.N), alpha=0.75, linewidths=0,
                   label=f"cluster {j} ({len(pts)})" if result.clusters.k <= 12 else None)
    index_of = {v.name: i for i, v in enumerate(result.fleet.vehicles)}
    per_vehicle = {v["name"]: v.get("coverage", {}) for v in result.plan.get("vehicles", [])}
    span = float(np.ptp(xy, axis=0).max()) if len(xy) > 1 else 100.0
    for pose in result.deployment.poses:
        i = index_of[pose.name]
        sensor = result.fleet.vehicles[i].sensor
        heading, d = pose.heading_enu_rad, (pose.x_enu_m, pose.y_enu_m)
        poly = body_to_enu(sensor.footprint_body_m(), heading, d)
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
        label = f"  {pose.name} ({pose.alt_m:g} m, {pose.yaw_deg:.0f}°"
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
    plt.close(fig)
    return out
