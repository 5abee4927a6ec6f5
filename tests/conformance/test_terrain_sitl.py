"""Terrain on the real autopilot: ``missionplan fly plan.json --sitl ardupilot --terrain dem.tif``
with the demo plan made over the synthetic demo terrain (a 60 m hill under one cluster, home on
584 m ground), inside a loopback-only network namespace. Judged from the vehicles' own messages
in the MCAP log: each one's last TERRAIN_REPORT shows its terrain loaded and nothing pending, and
its last GLOBAL_POSITION_INT altitude (AMSL) minus the DEM under it is its planned height above
the ground within 1.5 m.

Skipped without ``MISSIONPLAN_ARDUPILOT_BIN`` or where no network namespace can be made.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

REPO = Path(__file__).resolve().parents[2]


def _run(argv: list[str], env: dict, timeout_s: float) -> tuple[int, str]:
    r = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=timeout_s)
    return r.returncode, r.stdout + r.stderr


def _decode(raw: bytes):
    parser = M.MAVLink(None, 0, 0)
    parser.robust_parsing = True
    msgs = [m for m in parser.parse_buffer(raw) or [] if m.get_type() != "BAD_DATA"]
    return msgs[-1] if msgs else None


@pytest.fixture(scope="module")
def terrain_plan(tmp_path_factory) -> tuple[Path, Path]:
    """The synthetic demo DEM and the demo plan made over it (not at all without SITL)."""
    if not os.environ.get("MISSIONPLAN_ARDUPILOT_BIN"):
        pytest.skip("MISSIONPLAN_ARDUPILOT_BIN is not set: no ArduCopter SITL binary here")
    root = tmp_path_factory.mktemp("terrain")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    dem = root / "dem.tif"
    code, out = _run([sys.executable, "-m", "missionplan.cli", "demo-terrain", "--out", str(dem)], env, 120)
    assert code == 0, out
    code, out = _run([sys.executable, "-m", "missionplan.cli", "demo-targets", "--out", str(root / "geo.csv")],
                     env, 120)
    assert code == 0, out
    code, out = _run([sys.executable, "-m", "missionplan.cli", "plan", "--targets", str(root / "geo.csv"),
                      "--terrain", str(dem), "--out", str(root / "p"), "--no-log", "--no-picture"], env, 600)
    assert code == 0, out
    return dem, root / "p" / "plan.json"


@pytest.mark.sitl
@pytest.mark.timeout(1200)
def test_fly_over_the_demo_terrain_on_arducopter_sitl(tmp_path, sitl_tools, terrain_plan):
    from missionplan.log.reader import read_log
    from missionplan.planning.terrain import open_dem

    dem_path, plan_json = terrain_plan
    binary = sitl_tools.ardupilot_binary()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    log_path = tmp_path / "fly.mcap"
    argv = [sys.executable, "-m", "missionplan.cli", "fly", str(plan_json), "--sitl", "ardupilot",
            "--sitl-bin", binary, "--terrain", str(dem_path), "--speedup", "10", "--log", str(log_path),
            "--timeout-s", "400", "--ready-timeout-s", "300", "--watch-s", "0"]
    code, out = sitl_tools.in_fresh_netns(_run, argv, env, 900, timeout_s=1000)
    print(out)
    assert code == 0, out

    plan = json.loads(plan_json.read_text())
    agl = {v["sysid"]: v["agl_m"] for v in plan["vehicles"]}
    dem = open_dem(dem_path)
    log = read_log(log_path)
    missions = {m.sysid: m for m in log.missions()}
    assert sorted(missions) == sorted(agl)
    for sysid, mission in sorted(missions.items()):
        # the mission flies terrain-relative items
        assert any(it.frame == M.MAV_FRAME_GLOBAL_TERRAIN_ALT for it in mission.items), sysid
        rx = log.frames(sysid=sysid, direction="rx")
        reports = [f for f in rx if f.msg_name == "TERRAIN_REPORT"]
        assert reports, f"sysid {sysid}: no TERRAIN_REPORT in the log"
        rep = _decode(reports[-1].raw)
        assert rep.pending == 0 and rep.loaded > 0, (sysid, rep)
        pos = [f for f in rx if f.msg_name == "GLOBAL_POSITION_INT"]
        p = _decode(pos[-1].raw)
        ground = float(dem.height_amsl_m(p.lat * 1e-7, p.lon * 1e-7)[0])
        above = p.alt / 1000.0 - ground
        assert abs(above - agl[sysid]) <= 1.5, (sysid, above, agl[sysid], ground, out)
