"""Swarm ground side: N simulated vehicles (``missionplan sim``, 254 per port, in a child
process) receive and verify their missions over loopback, and how the time grows with N.

    python bench/bench_swarm_upload.py [--vehicles 100 250 500 1000] [--repeats 3]

The simulated vehicles stream telemetry at a fifth of the default rates (``sim
--telemetry-scale 5``: position at 1 Hz), as a swarm sharing radio links would; at full rate
1,000 vehicles send ~20,000 frames/s that the ground receives (and records) while it uploads.

Prints, per N: links, median wall time of the verified upload, per-vehicle time, the ground
process's CPU time per vehicle (what the uploader itself costs: constant per vehicle when it is
linear; the simulator in the other process is what saturates first), retries, failures, and
the time ratio against the smallest N scaled linearly (1.00 = linear). The recorder's cost
rides along: the same upload with an MCAP log, CPU per vehicle and wall ratio against without.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from missionplan import operations as ops  # noqa: E402
from missionplan.types import Deployment, GeoOrigin, VehiclePose  # noqa: E402

PER_LINK = 254
TELEMETRY_SCALE = 5.0     # position and attitude at 1 Hz per vehicle: 254 vehicles share a radio


def _free_base_port(n_links: int) -> int:
    for base in range(20000, 60000, 97):
        socks = []
        try:
            for k in range(n_links):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free ports")


def swarm(n: int) -> tuple[Deployment, int]:
    poses = []
    for i in range(n):
        link, sysid = divmod(i, PER_LINK)
        poses.append(VehiclePose(name=f"d{i:04d}", sysid=sysid + 1, sensor_kind="camera", cluster=i,
                                 x_enu_m=0.0, y_enu_m=0.0, heading_enu_rad=0.0,
                                 lat_deg=33.66 + (i % 100) * 1e-4, lon_deg=-117.85 + (i // 100) * 1e-4,
                                 alt_m=30.0 + i % 7, yaw_deg=float(i % 360), gimbal_pitch_deg=-45.0, cost=1.0,
                                 link=f"link{link}"))
    n_links = -(-n // PER_LINK)
    return Deployment(origin=GeoOrigin(33.66, -117.85, 0.0), home_lat_deg=33.659, home_lon_deg=-117.849,
                      poses=tuple(poses), idle=(), coverage_fraction=1.0, expected_detections=1.0,
                      total_cost=1.0), n_links


def run(n: int, repeats: int, log: bool) -> dict:
    dep, n_links = swarm(n)
    base = _free_base_port(n_links)
    sim = subprocess.Popen([sys.executable, "-m", "missionplan.cli", "sim", "--vehicles", str(n), "--port",
                            str(base), "--telemetry-scale", str(TELEMETRY_SCALE)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           env=dict(os.environ, PYTHONPATH=str(REPO)))
    try:
        for line in sim.stdout:
            if "simulated fleet running" in line:
                break
        conns = ops.parse_connections([f"link{k}=udpout:127.0.0.1:{base + k}" for k in range(n_links)], dep)
        times, retries, failed, log_ratio, log_cpu_ms = [], [], [], None, None
        policy = ops.MissionPolicy(autopilot="ardupilot")
        cpu = []
        for r in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            rep = ops.upload(dep, conns, policy=policy)
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            retries.append(sum(x.retries for x in rep.results))
            failed.append(sum(not x.ok for x in rep.results))
        if log:
            from missionplan.log.writer import Recorder

            with tempfile.TemporaryDirectory() as d:
                logged, logged_cpu = [], []
                for r in range(repeats):
                    rec = Recorder(Path(d) / f"u{r}.mcap", command_line=["bench"])
                    t0, c0 = time.perf_counter(), time.process_time()
                    ops.upload(dep, conns, policy=policy, recorder=rec)
                    rec.close()
                    logged.append(time.perf_counter() - t0)
                    logged_cpu.append(time.process_time() - c0)
                log_ratio = statistics.median(logged) / statistics.median(times)
                log_cpu_ms = 1000 * statistics.median(logged_cpu) / n
        return {"n": n, "links": n_links, "median_s": statistics.median(times), "retries": max(retries),
                "failed": max(failed), "log_ratio": log_ratio, "cpu_ms": 1000 * statistics.median(cpu) / n,
                "log_cpu_ms": log_cpu_ms}
    finally:
        sim.terminate()
        sim.wait(10)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--vehicles", type=int, nargs="+", default=[100, 250, 500, 1000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-log", action="store_true", help="skip the with-recording runs")
    a = ap.parse_args()
    rows = [run(n, a.repeats, not a.no_log) for n in a.vehicles]
    base = rows[0]
    print(f"| vehicles | links | verified upload, median s | wall ms per vehicle | ratio to linear from "
          f"{base['n']} | ground CPU ms per vehicle (with log) | retries (worst run) | failed | wall with "
          f"log / without |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        lin = (r["median_s"] / r["n"]) / (base["median_s"] / base["n"])
        lr = f"{r['log_ratio']:.2f}" if r["log_ratio"] is not None else "-"
        lc = f" ({r['log_cpu_ms']:.2f})" if r["log_cpu_ms"] is not None else ""
        print(f"| {r['n']:,} | {r['links']} | {r['median_s']:.2f} | {1000 * r['median_s'] / r['n']:.1f} | "
              f"{lin:.2f} | {r['cpu_ms']:.2f}{lc} | {r['retries']} | {r['failed']} | {lr} |")


if __name__ == "__main__":
    main()
