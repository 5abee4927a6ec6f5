"""What an operator in the field hits with `fly`: vehicles whose own home is not the plan's,
Ctrl-C with the fleet in the air, tables that show only values that exist."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from missionplan.cli import main
from sitl.mock_vehicle import MockVehicle

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def plan_json(demo_plan_dir):
    """The shared demo plan's plan.json (read only)."""
    return demo_plan_dir / "plan.json"


@pytest.mark.timeout(120)
def test_fly_refuses_vehicles_whose_home_is_2_km_from_the_plans(plan_json, capsys):
    home = json.loads(plan_json.read_text())["home"]
    lat, lon = float(home["lat_deg"]), float(home["lon_deg"])
    vs = [MockVehicle(s, autopilot="ardupilot", speedup=20.0, home_lat_deg=lat + 0.018,
                      home_lon_deg=lon).start() for s in (1, 2, 3, 4)]
    try:
        argv = ["fly", str(plan_json), "--no-log", "--ready-timeout-s", "60"]
        for v in vs:
            argv += ["--connect", f"uav{v.sysid}={v.connection_string}"]
        code = main(argv)
        armed = [v.state.armed for v in vs]
    finally:
        for v in vs:
            v.stop()
    out, err = capsys.readouterr()
    assert code == 4, out + err
    assert not any(armed), armed
    assert err.count("\n") == 1 and "flight failed for 4 of 4" in err, err
    assert f"{lat + 0.018:.7f},{lon:.7f}" in err and f"from the plan's home {lat:.7f},{lon:.7f}" in err
    assert "tolerance 50 m" in err and "not armed" in err
