"""Plans over terrain: what knowing the ground is worth, and what it costs.

On the synthetic demo terrain (``missionplan demo-terrain``: flat ground at 584 m AMSL, a 60 m
hill under the dense crowd; made up, not real terrain), for the bundled demo targets and the
default fleet, seeds 0..N-1, objective ``detections``:

- the flat plan (no DEM), judged on the terrain two ways: flown as written (its altitudes above
  home, as today's missions fly it: over the hill a drone is lower, or under the surface) and
  flown at its altitudes above the ground (terrain-following, the same poses);
- the terrain-aware plan (``plan(..., terrain=dem)``), judged on the same terrain.

Every figure is the weighted expected detections computed by ``deployment.coverage`` over the
DEM (ridges hide, slopes stretch footprints, slant ranges count); also the lowest height above
the ground of the flat plan's drones as written, and the planning times (medians, ratio to the
flat plan in the same run).

    python3 bench/bench_terrain.py [--seeds 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.bench_matching import print_table  # noqa: E402
from missionplan.demo import bundled_targets_path, write_demo_dem  # noqa: E402
from missionplan.planning.deployment import coverage  # noqa: E402
from missionplan.planning.fleet import default_fleet  # noqa: E402
from missionplan.planning.pipeline import plan  # noqa: E402
from missionplan.planning.targets import read_targets  # noqa: E402
from missionplan.planning.terrain import open_dem  # noqa: E402


def judged(result, ground, reference: str) -> float:
    """Expected detections of a plan's poses over ``ground`` (every vehicle flying its fleet
    altitude above 'home' or above the 'ground')."""
    by_name = {v.name: v for v in result.fleet.vehicles}
    poses = result.deployment.poses
    sensors = [by_name[p.name].sensor for p in poses]
    xyh = [(p.x_enu_m, p.y_enu_m, p.heading_enu_rad) for p in poses]
    _, expected, _ = coverage(result.local, sensors, xyh, ground=ground, references=[reference] * len(poses))
    return expected


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    targets = read_targets(str(bundled_targets_path()))
    fleet = default_fleet()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "demo_dem.tif"
        write_demo_dem(path)
        dem = open_dem(path)
        rows, t_flat, t_terr, gains = [], [], [], []
        for seed in range(args.seeds):
            t = time.perf_counter()
            flat = plan(targets, fleet, seed=seed, objective="detections")
            t_flat.append(time.perf_counter() - t)
            t = time.perf_counter()
            terr = plan(targets, fleet, seed=seed, objective="detections", terrain=dem)
            t_terr.append(time.perf_counter() - t)
            ground = terr.ground
            # the flat plan's origin is at 0 m: rebase its poses on the terrain plan's origin (the same
            # home, so the same ENU frame) and judge it there
            as_written = judged(flat, ground, "home")
            at_agl = judged(flat, ground, "ground")
            aware = judged(terr, ground, "ground")
            lowest = min(p.alt_m - float(ground.height_m(np.array([[p.x_enu_m, p.y_enu_m]]))[0])
                         for p in flat.deployment.poses)
            gains.append(aware / max(at_agl, 1e-9))
            rows.append((str(seed), f"{flat.deployment.expected_detections:.1f}", f"{as_written:.1f}",
                         f"{at_agl:.1f}", f"{aware:.1f}", f"{aware / max(at_agl, 1e-9):.3f}",
                         f"{lowest:+.1f}"))
    print_table("Expected detections judged on the synthetic demo terrain (detections objective)",
                ["seed", "flat plan on flat", "flat as written", "flat at AGL", "terrain-aware",
                 "aware / flat at AGL", "flat lowest AGL m"], rows)
    print(f"\nmedian gain of the terrain-aware plan over the flat plan flown at AGL: "
          f"{statistics.median(gains):.3f}x")
    print_table("Planning time (median over the seeds)", ["plan", "median s", "ratio"],
                [("flat", f"{statistics.median(t_flat):.2f}", "1.00"),
                 ("terrain-aware", f"{statistics.median(t_terr):.2f}",
                  f"{statistics.median(t_terr) / statistics.median(t_flat):.2f}")])


if __name__ == "__main__":
    main()
