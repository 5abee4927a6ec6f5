"""End to end on the real autopilot with an airspace: the demo planned around its zones, flown
with ``missionplan fly plan.json --fence`` on four ArduCopter SITL instances (inside a
loopback-only network namespace), then judged by the test itself: each vehicle's fence and rally
points, downloaded by the test over its own link, equal what was planned; every vehicle arrives;
no position in the vehicles' own telemetry in the log lies inside an exclusion zone.

The instances are started by the test (``sitl.bridge.launch_sitl``, as ``fly --sitl`` does) and
``fly`` attaches with ``--connect``, so that they are still running for the test's download.
Skipped without ``MISSIONPLAN_ARDUPILOT_BIN`` or where no network namespace can be made.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[2]
MARGIN_M = 5.0


def _run(argv: list[str], env: dict, timeout_s: float) -> tuple[int, str]:
    r = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=timeout_s)
    return r.returncode, r.stdout + r.stderr


@pytest.fixture(scope="module")
def zoned_plan(tmp_path_factory) -> Path:
    if not os.environ.get("MISSIONPLAN_ARDUPILOT_BIN"):
        pytest.skip("MISSIONPLAN_ARDUPILOT_BIN is not set: no ArduCopter SITL binary here")
    from missionplan.demo import bundled_targets_path, demo_airspace

    tmp = tmp_path_factory.mktemp("zoned")
    zones = tmp / "zones.geojson"
    zones.write_text(json.dumps(demo_airspace(margin_m=MARGIN_M)))
    code, out = _run([sys.executable, "-m", "missionplan.cli", "plan", "--targets", str(bundled_targets_path()),
                      "--out", str(tmp / "p"), "--no-log", "--no-picture", "--airspace", str(zones),
                      "--autopilot", "ardupilot"],
                     dict(os.environ, PYTHONPATH=str(REPO)), 300)
    assert code == 0, out
    return tmp / "p" / "plan.json"


def _fly_fenced_and_download(plan_json: str, binary: str, run_dir: str, log_path: str, link_class):
    """In the namespace: four instances, ``fly --connect ... --fence``, then the test's own
    download of each vehicle's fence and rally points."""
    from missionplan.planning.planfile import read_plan
    from sitl.bridge import launch_sitl

    _, dep = read_plan(plan_json)
    fleets, conns = launch_sitl(dep, kind="ardupilot", binary=binary, speedup=10.0, run_dir=run_dir,
                                settle_s=1.0, progress=None)
    try:
        argv = [sys.executable, "-m", "missionplan.cli", "fly", plan_json, "--fence", "--log", log_path,
                "--timeout-s", "300", "--watch-s", "0"]
        for p in dep.poses:
            argv += ["--connect", f"{p.name}={conns[p.sysid]}"]
        code, out = _run(argv, dict(os.environ, PYTHONPATH=str(REPO)), 600)
        stored = {}
        for p in dep.poses:
            link = link_class(conns[p.sysid], p.sysid)
            try:
                link.heartbeat()
                rows = lambda got: [(m.command, m.x, m.y, float(m.param1), float(m.z)) for m in got]  # noqa: E731
                stored[p.name] = {"fence": rows(link.download(mission_type=1)),
                                  "rally": rows(link.download(mission_type=2)),
                                  "fence_enable": float(link.set_param("FENCE_ENABLE", 1, 2).param_value)}
            finally:
                link.close()
        return code, out, stored
    finally:
        for f in fleets:
            f.stop()


def _inside_exclusion(spec, lat: float, lon: float) -> str | None:
    """The exclusion zone (of the spec, exact circles) a position lies in, or None."""
    from shapely import Point, Polygon

    from missionplan import geo
    from missionplan.types import GeoOrigin

    here = GeoOrigin(lat, lon, 0.0)
    for z in spec.zones:
        if z.kind != "exclusion":
            continue
        if z.is_circle:
            if geo.horizontal_distance_m(lat, lon, *z.center_lat_lon_deg) < z.radius_m:
                return z.name
        else:
            la, lo = zip(*z.vertices_lat_lon_deg)
            if Polygon(geo.to_enu_xy(here, list(la), list(lo))).contains(Point(0.0, 0.0)):
                return z.name
    return None


@pytest.mark.sitl
@pytest.mark.timeout(1200)
def test_fly_fenced_plan_on_four_arducopter_sitl_instances(tmp_path, sitl_tools, zoned_plan):
    from missionplan.log.reader import read_log
    from missionplan.planning.planfile import read_plan
    from missionplan.vehicles.fence import fence_items, rally_items

    binary = sitl_tools.ardupilot_binary()
    log_path = tmp_path / "fly.mcap"
    code, out, stored = sitl_tools.in_fresh_netns(_fly_fenced_and_download, str(zoned_plan), binary,
                                                  str(tmp_path / "run"), str(log_path), sitl_tools.Link,
                                                  timeout_s=900)
    print(out)
    assert code == 0, out                                   # every vehicle uploaded, fenced, arrived
    _, dep = read_plan(zoned_plan)
    spec = dep.airspace
    want_fence = [(i.command, i.x, i.y, float(i.param1)) for i in fence_items(spec)]
    want_rally = [(i.x, i.y, float(i.z)) for i in rally_items(spec, "ardupilot")]
    assert sorted(stored) == sorted(p.name for p in dep.poses)
    for name, got in stored.items():
        assert [r[:4] for r in got["fence"]] == want_fence, name
        assert [(r[1], r[2], r[4]) for r in got["rally"]] == want_rally, name
        assert got["fence_enable"] == 1.0, name
    rows = [line.split() for line in out.splitlines() if "holding pose" in line and "ardupilot" in line]
    assert len(rows) == 4, out

    log = read_log(log_path)
    fenced = [m.data for m in log.iter_messages() if m.topic.endswith("fence_parameters")]
    assert len(fenced) == 4 and all(e["ok"] for e in fenced), fenced
    seen = 0
    for p in dep.poses:
        for f in log.frames(sysid=p.sysid, direction="rx"):
            if f.msg_name != "GLOBAL_POSITION_INT":
                continue
            lat, lon = f.fields["lat"] / 1e7, f.fields["lon"] / 1e7
            if lat == 0 and lon == 0:                      # before the EKF has an origin
                continue
            seen += 1
            zone = _inside_exclusion(spec, lat, lon)
            assert zone is None, f"{p.name} at {lat:.7f} {lon:.7f} inside exclusion zone {zone}"
    assert seen > 100
    # a vehicle whose straight leg crossed a zone flew its via points (they are in its mission)
    around = [v for v in dep.transit.vehicles if v.outbound]
    assert around, "the plan has no leg around a zone"
    missions = {m.vehicle: m for m in log.missions()}
    for v in around:
        items = {(i.x, i.y) for i in missions[v.name].items if i.command == M.MAV_CMD_NAV_WAYPOINT}
        assert all((round(w.lat_deg * 1e7), round(w.lon_deg * 1e7)) in items for w in v.outbound)
    assert not math.isnan(seen)
