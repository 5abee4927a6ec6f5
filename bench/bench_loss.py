"""A vehicle lost in flight on the real ArduCopter: ``missionplan fly PLAN --connect ...`` to four
SITL instances; once all four hold their poses one instance is killed; the survivors are
re-planned and re-tasked. Prints the timings (from the lost vehicle's last HEARTBEAT, wall
seconds) and the expected detections before the loss, after it without a re-plan, after the
re-plan (at the poses the survivors reached, from their telemetry in the log) and of a fresh
plan for the three survivors.

SITL binds every address: run it in a loopback-only namespace, holding the SITL lock::

    flock /work/tools/sitl.lock unshare -n sh -c 'ip link set lo up; \\
        MISSIONPLAN_ARDUPILOT_BIN=... python bench/bench_loss.py --speedup 1'

``tests/conformance/test_e2e_loss_sitl.py`` runs the same scenario (``run_loss``) at speed-up 10.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
KILLED_SYSID = 3


def run_loss(plan_json: str, binary: str, run_dir: str, log_path: str, *, speedup: float = 10.0,
             watch_s: float = 45.0, lost_after_s: float = 3.0, on_loss: str = "replan",
             timeout_s: float = 600.0) -> dict[str, Any]:
    """Launch one ArduCopter SITL per pose, fly the plan with ``fly --connect``, kill the
    instance of ``KILLED_SYSID`` once the CLI says all hold; returns the CLI's exit code and
    output, and the wall time (``time.time()``) of the kill."""
    from missionplan.planning.planfile import read_plan
    from sitl.bridge import launch_sitl

    _, dep = read_plan(plan_json)
    fleets, conns = launch_sitl(dep, kind="ardupilot", binary=binary, speedup=speedup, run_dir=run_dir,
                                settle_s=1.0, progress=None)
    killed: dict[str, Any] = {}
    lines: list[str] = []
    try:
        argv = [sys.executable, "-m", "missionplan.cli", "fly", plan_json, "--log", log_path, "--timeout-s", "600",
                "--watch-s", str(watch_s), "--lost-after-s", str(lost_after_s), "--on-loss", on_loss]
        for p in dep.poses:
            argv += ["--connect", f"{p.name}={conns[p.sysid]}"]
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                env=dict(os.environ, PYTHONPATH=str(REPO)))
        timer = threading.Timer(timeout_s, proc.kill)
        timer.start()
        try:
            for line in proc.stdout:
                lines.append(line.rstrip("\n"))
                if "holding their poses:" in line and not killed:
                    fleet = next(f for f in fleets if KILLED_SYSID in f.connection_strings())
                    fleet.instance(KILLED_SYSID).process.kill()
                    killed["at_wall_s"] = time.time()
            code = proc.wait()
        finally:
            timer.cancel()
    finally:
        for f in fleets:
            f.stop()
    return {"code": code, "out": "\n".join(lines), "killed_at": killed.get("at_wall_s")}


def _decode(raw: bytes):
    from pymavlink.dialects.v20 import ardupilotmega as M

    parser = M.MAVLink(None, 0, 0)
    parser.robust_parsing = True
    msgs = [m for m in parser.parse_buffer(raw) or [] if m.get_type() != "BAD_DATA"]
    return msgs[-1] if msgs else None


def planned_pose(mission) -> dict[str, float | None]:
    """Where a deployment mission puts the vehicle: its last navigation item, CONDITION_YAW, gimbal."""
    nav = [it for it in mission.items if it.command in (16, 17, 19)]
    yaw = [it.param1 for it in mission.items if it.command == 115]
    pitch = [it.param1 for it in mission.items if it.command == 1000]
    last = nav[-1]
    return {"lat_deg": last.x * 1e-7, "lon_deg": last.y * 1e-7, "alt_m": float(last.z),
            "yaw_deg": yaw[-1] if yaw else None, "pitch_deg": pitch[-1] if pitch else None}


def flown_poses(log) -> dict[int, dict[str, float]]:
    """Each vehicle's last position, altitude, heading and gimbal pitch from its own telemetry."""
    out = {}
    for m in log.missions():
        rx = log.frames(sysid=m.sysid, direction="rx")
        pos = [f for f in rx if f.msg_name == "GLOBAL_POSITION_INT"]
        gim = [f for f in rx if f.msg_name == "GIMBAL_DEVICE_ATTITUDE_STATUS"]
        if not pos:
            continue
        p = _decode(pos[-1].raw)
        pitch = None
        if gim:
            w, x, y, z = _decode(gim[-1].raw).q
            pitch = math.degrees(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))
        out[m.sysid] = {"lat_deg": p.lat * 1e-7, "lon_deg": p.lon * 1e-7, "alt_m": p.relative_alt / 1000.0,
                        "yaw_deg": p.hdg / 100.0, "pitch_deg": pitch, "time_ns": pos[-1].log_time_ns}
    return out


def detections(plan: dict, poses: dict[str, tuple[float, float, float]]) -> float:
    """Weighted expected detections of the fleet's vehicles ``poses`` (name -> lat, lon, yaw)."""
    from missionplan import geo
    from missionplan.planning.fleet import fleet_from_dict
    from missionplan.planning.objective import expected_detections
    from missionplan.planning.pipeline import localise
    from missionplan.planning.targets import read_targets

    fleet = fleet_from_dict(plan["inputs"]["fleet"])
    targets = read_targets(plan["inputs"]["targets"]["file"])
    local, _, _ = localise(targets, fleet)
    vehicles = [v for v in fleet.vehicles if v.name in poses]
    enu = {}
    for i, v in enumerate(vehicles):
        lat, lon, yaw = poses[v.name]
        x, y = geo.to_enu_xy(local.origin, [lat], [lon])[0]
        enu[i] = (float(x), float(y), float(geo.yaw_deg_to_heading_enu_rad(yaw)))
    return float(expected_detections([v.sensor for v in vehicles], local.xy_enu_m, local.weight, enu))


def fresh_detections(plan: dict, names: list[str]) -> float:
    """Weighted expected detections of a fresh plan (``missionplan plan``'s) for these vehicles."""
    from dataclasses import replace

    from missionplan.planning.fleet import fleet_from_dict
    from missionplan.planning.pipeline import plan as make_plan
    from missionplan.planning.targets import read_targets

    fleet = fleet_from_dict(plan["inputs"]["fleet"])
    sub = replace(fleet, vehicles=tuple(v for v in fleet.vehicles if v.name in names))
    res = make_plan(read_targets(plan["inputs"]["targets"]["file"]), sub, seed=int(plan["inputs"]["seed"]),
                    objective="detections")
    return detections(plan, {p.name: (p.lat_deg, p.lon_deg, p.yaw_deg) for p in res.deployment.poses})


def figures(plan: dict, log) -> dict[str, Any]:
    """The run's figures from its log: timings of the re-task, detections before and after."""
    first = {p["name"]: (p["lat_deg"], p["lon_deg"], p["yaw_deg"]) for p in plan["vehicles"]}
    retasks = [m.data for m in log.messages.get("/run/retask", [])]
    losses = [m.data for m in log.messages.get("/run/vehicle_lost", [])] or \
        [e.data for e in log.vehicle_events("vehicle_lost")]
    lost = {x["vehicle"] for x in losses}
    survivors = [n for n in first if n not in lost]
    flown = flown_poses(log)
    by_name = {m.vehicle: m.sysid for m in log.missions()}
    after = {n: (flown[by_name[n]]["lat_deg"], flown[by_name[n]]["lon_deg"], flown[by_name[n]]["yaw_deg"])
             for n in survivors if by_name.get(n) in flown}
    return {"losses": losses, "retasks": retasks,
            "before": detections(plan, first),
            "hold": detections(plan, {n: first[n] for n in survivors}),
            "after": detections(plan, after) if after else None,
            "fresh": fresh_detections(plan, survivors)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--plan", help="plan.json (default: the demo plan, planned into a temporary folder)")
    ap.add_argument("--watch-s", type=float, default=None, help="default: 120 / speed-up + 30")
    args = ap.parse_args()
    from missionplan.log.reader import read_log
    from missionplan.planning.planfile import read_plan

    binary = os.environ.get("MISSIONPLAN_ARDUPILOT_BIN")
    if not binary:
        print("MISSIONPLAN_ARDUPILOT_BIN is not set", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="bench-loss-") as tmp:
        plan_json = args.plan
        if plan_json is None:
            from missionplan.cli import main as cli
            from missionplan.demo import bundled_targets_path

            assert cli(["plan", "--targets", str(bundled_targets_path()), "--out", f"{tmp}/plan", "--no-log"]) == 0
            plan_json = f"{tmp}/plan/plan.json"
        log_path = f"{tmp}/fly.mcap"
        watch_s = args.watch_s if args.watch_s is not None else 120.0 / args.speedup + 30.0
        t0 = time.monotonic()
        got = run_loss(plan_json, binary, f"{tmp}/run", log_path, speedup=args.speedup, watch_s=watch_s)
        wall = time.monotonic() - t0
        print(got["out"])
        plan, _ = read_plan(plan_json)
        fig = figures(plan, read_log(log_path))
    print()
    print(f"speed-up {args.speedup:g}, exit {got['code']}, {wall:.0f} s wall in all")
    print(f"{'from the last heartbeat (wall s)':<40} {'noticed':>8} {'verified':>9} {'arrived':>8}")
    for r in fig["retasks"]:
        t = r["timings"]
        arrived = "-" if t["arrived_s"] is None else f"{t['arrived_s']:.1f}"
        print(f"{'lost ' + ', '.join(r['lost']):<40} {t['noticed_s']:>8.1f} {t['verified_s']:>9.1f} {arrived:>8}")
    print(f"{'expected detections':<40} {'value':>8} {'of fresh':>9}")
    for key, label in (("before", "before the loss (4 vehicles)"), ("hold", "after, survivors left as they are"),
                       ("after", "after the re-plan (as flown)"), ("fresh", "a fresh plan for the survivors")):
        v = fig[key]
        print(f"{label:<40} {v:>8.1f} {v / fig['fresh']:>9.1%}" if v is not None else f"{label:<40} {'-':>8}")
    return 0 if got["code"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
