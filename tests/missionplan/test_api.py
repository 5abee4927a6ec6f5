"""The public API as a user calls it: re-exported lazily from ``missionplan``, one way in (the
façade), every plan written with its mission policy, and the README's Python lines running."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import missionplan as mp
from missionplan import geo
from missionplan.types import GeoOrigin, Targets

REPO = Path(__file__).resolve().parents[2]
HEAVY = ("numpy", "scipy", "sklearn", "matplotlib", "pymavlink", "mcap")
MAV_CMD_NAV_LOITER_TIME, MAV_CMD_NAV_RETURN_TO_LAUNCH = 19, 20


def _python(code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          cwd=REPO, timeout=120)


# --------------------------------------------------------------------------- import cost


@pytest.mark.parametrize("step", ["import missionplan, missionplan.cli",
                                  "from missionplan.cli import main\ntry:\n    main(['--help'])\n"
                                  "except SystemExit:\n    pass",
                                  "from missionplan.cli import main\ntry:\n    main(['fly', '--help'])\n"
                                  "except SystemExit:\n    pass"])
def test_import_and_help_import_nothing_heavy(step):
    r = _python(f"import sys\n{step}\nprint('HEAVY', sorted(m for m in {HEAVY!r} if m in sys.modules))")
    assert r.returncode == 0, r.stderr
    assert "HEAVY []" in r.stdout.splitlines(), r.stdout


def test_the_api_names_resolve_lazily_to_their_modules():
    from missionplan import operations
    from missionplan.log import reader
    from missionplan.planning import pipeline

    assert mp.plan is pipeline.plan and mp.GroundStation is operations.GroundStation
    assert mp.read_log is reader.read_log and mp.write_plan is operations.write_plan
    assert {"plan", "read_targets", "read_fleet", "GroundStation", "upload", "fly"} <= set(dir(mp))
    with pytest.raises(AttributeError, match="no attribute 'nonesuch'"):
        mp.nonesuch


# --------------------------------------------------------------------------- plans carry their policy


def _small_plan(n_vehicles: int = 2):
    """Two tight target clusters 160 m apart near the origin, planned for the first vehicles of
    the default fleet (seed 0)."""
    rng = np.random.default_rng(0)
    xy = np.vstack([rng.normal([-80, 0], 12, (60, 2)), rng.normal([80, 0], 12, (60, 2))])
    lat, lon = geo.from_enu_ground(GeoOrigin(33.66, -117.85), xy)
    targets = Targets(lat, lon, np.ones(len(lat)), tuple(map(str, range(len(lat)))), "geo.csv")
    fleet = mp.default_fleet()
    fleet = replace(fleet, vehicles=fleet.vehicles[:n_vehicles])
    return mp.plan(targets, fleet, seed=0, clusters=2, workers=1)


def test_a_plan_written_through_the_api_carries_its_policy_and_reads_back_as_it(tmp_path):
    result = _small_plan()
    policy = mp.MissionPolicy(autopilot="px4", hold_s=12.0)
    written = mp.write_plan(result, tmp_path / "plans", policy=policy, picture=False)
    assert sorted(p.name for p in written) == ["plan.geojson", "plan.json", "uav1.plan", "uav1.waypoints",
                                               "uav2.plan", "uav2.waypoints"]
    plan, dep = mp.read_plan(tmp_path / "plans" / "plan.json")
    assert plan["missions"] == {"autopilot": "px4", "hold_s": 12.0,
                                "autopilot_by_vehicle": {"uav1": "px4", "uav2": "px4"}}
    assert mp.MissionPolicy.from_plan(plan) == policy
    # the exported files are the policy's missions: hold 12 s at the pose, then return
    wpl = (tmp_path / "plans" / "uav1.waypoints").read_text().splitlines()[1:]
    rows = [line.split("\t") for line in wpl]
    # (and back to its launch pad by mission legs: a NAV_LAND there, 21)
    loiter = [r for r in rows if r[3] == str(MAV_CMD_NAV_LOITER_TIME)]
    assert rows[-1][3] == "21" and len(loiter) == 1 and float(loiter[0][4]) == 12.0
    # the plan without a policy: the default one, written all the same
    mp.write_plan(result, tmp_path / "default", picture=False)
    plan, _ = mp.read_plan(tmp_path / "default" / "plan.json")
    assert plan["missions"] == {"autopilot": None, "hold_s": None,
                                "autopilot_by_vehicle": {"uav1": "ardupilot", "uav2": "ardupilot"}}


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_demo_plan_json_carries_its_policy_block(tmp_path, capsys):
    from missionplan.cli import main

    out, log = tmp_path / "plans", tmp_path / "demo.mcap"
    code = main(["demo", "--out", str(out), "--log", str(log), "--speedup", "40", "--autopilot", "px4"])
    shown = capsys.readouterr().out
    assert code == 0, shown
    plan = json.loads((out / "plan.json").read_text())
    want = {"autopilot": "px4", "hold_s": None,
            "autopilot_by_vehicle": {f"uav{i}": "px4" for i in range(1, 5)}}
    assert plan["missions"] == want
    assert mp.read_log(log).plan["missions"] == want          # the log holds the same plan
    assert shown.count("holding pose") == 4 and f"log: {log}" in shown


# --------------------------------------------------------------------------- a hold chosen when planning


def _arrived_at_s(log, vehicle, pose) -> float:
    """Vehicle seconds (its time_boot_ms) of the first position the log has of it at its pose."""
    for f in log.frames(vehicle=vehicle, direction="rx"):
        if f.msg_name == "GLOBAL_POSITION_INT":
            d = geo.horizontal_distance_m(f.fields["lat"] / 1e7, f.fields["lon"] / 1e7, pose.lat_deg,
                                          pose.lon_deg)
            if d <= 1.0 and abs(f.fields["relative_alt"] / 1000 - pose.alt_m) <= 1.0:
                return f.fields["time_boot_ms"] / 1000
    raise AssertionError(f"{vehicle}: never at its pose in the log")


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_hold_chosen_when_planning_holds_that_long_and_returns_when_flown_later(tmp_path, capsys):
    """Planned in Python with hold_s, written, flown later with ``missionplan fly`` (vehicles that
    outlive the command, as ``missionplan sim --plan`` runs them): each holds its pose for the
    planned time of its own clock, then goes home and lands."""
    import time

    from missionplan.cli import main
    from missionplan.run import VehicleKey
    from sitl.fleet import MockFleet

    hold_s = 90.0
    result = _small_plan()
    mp.write_plan(result, tmp_path / "plans", policy=mp.MissionPolicy(hold_s=hold_s), picture=False)
    plan_json, log = tmp_path / "plans" / "plan.json", tmp_path / "fly.mcap"
    _, dep = mp.read_plan(plan_json)
    fleet = MockFleet(2, speedup=20.0, home_lat_deg=dep.home_lat_deg, home_lon_deg=dep.home_lon_deg,
                      home_alt_m=float(dep.origin.alt_m)).start()
    try:
        code = main(["fly", str(plan_json), "--connect", fleet.connection_strings()[1], "--log", str(log),
                     "--timeout-s", "120", "--watch-s", "0"])
        assert code == 0, capsys.readouterr()
        read = mp.read_log(log)
        for p in dep.poses:               # what each vehicle was told: hold that long, then return
            (m,) = [m for k, m in read.vehicle_missions().items() if k.sysid == p.sysid]
            # (then back to its pad by mission legs: a NAV_LAND there, 21)
            assert [it.param1 for it in m.items if it.command == MAV_CMD_NAV_LOITER_TIME] == [hold_s]
            assert m.items[-1].command == 21
        # then the vehicles' own telemetry (stamped with their clock, so a slow test thread
        # cannot shift it): the last position at the pose, until every one is on the ground
        # (fly itself watched them back down: the log holds their own frames to the end)
        left_s = {p.sysid: None for p in dep.poses}
        for p in dep.poses:
            for f in read.frames(sysid=p.sysid, direction="rx"):
                if f.msg_name == "GLOBAL_POSITION_INT" and geo.horizontal_distance_m(
                        f.fields["lat"] / 1e7, f.fields["lon"] / 1e7, p.lat_deg, p.lon_deg) <= 1.0 \
                        and abs(f.fields["relative_alt"] / 1000 - p.alt_m) <= 1.0:
                    left_s[p.sysid] = f.fields["time_boot_ms"] / 1000
        homes = {p.sysid: fleet.vehicle(p.sysid).state for p in dep.poses}
    finally:
        fleet.stop()
    for p in dep.poses:
        (flown,) = read.vehicle_events("flight_result", vehicle=VehicleKey(p.sysid))
        assert flown.data["ok"], flown.data
        held_s = left_s[p.sysid] - _arrived_at_s(read, VehicleKey(p.sysid), p)
        # the planned hold, seen within 1 m of the pose at the telemetry rate (the vehicle counts
        # its hold from its own acceptance radius: measured 88.7 s of 90), plus the turn to the
        # planned heading before the loiter item starts; not the endless loiter of a lost policy
        assert hold_s - 5.0 <= held_s <= hold_s + 15.0, (p.name, held_s)
        s = homes[p.sysid]
        assert s.landed and not s.armed, (p.name, s)
        pad = dep.transit.for_vehicle(p.name)                  # back on its own launch pad
        assert geo.horizontal_distance_m(s.lat_deg, s.lon_deg, pad.pad_lat_deg, pad.pad_lon_deg) < 1.0


# --------------------------------------------------------------------------- the README's lines


def _readme_snippet() -> str:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text.split("### From Python", 1)[1]
    (code,) = re.findall(r"```python\n(.*?)```", section.split("\n### ", 1)[0], flags=re.S)
    return code


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_readme_python_lines_plan_upload_and_fly_on_the_simulated_fleet(tmp_path, monkeypatch):
    from missionplan.demo import DEMO_ORIGIN, write_demo_targets
    from sitl.fleet import MockFleet

    code = _readme_snippet()
    assert 8 <= len(code.strip().splitlines()) <= 14, code
    conn = "udpout:127.0.0.1:14550"
    assert code.count(f'"{conn}"') == 1
    monkeypatch.chdir(tmp_path)
    write_demo_targets(tmp_path / "geo.csv")
    # the vehicles stand where `missionplan sim --plan` would put them: at the plan's home
    fleet = MockFleet(4, speedup=40.0, home_lat_deg=DEMO_ORIGIN.lat_deg, home_lon_deg=DEMO_ORIGIN.lon_deg,
                      home_alt_m=0.0).start()
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            exec(compile(code.replace(conn, fleet.connection_strings()[1]), "README.md", "exec"), {})
    finally:
        fleet.stop()
    lines = out.getvalue().splitlines()
    assert lines[0] == "[True, True, True, True]", lines
    flights = [line.split() for line in lines[1:]]
    assert [f[:2] for f in flights] == [[f"uav{i}", "True"] for i in range(1, 5)], lines
    for f in flights:
        assert float(f[2]) < 1.0 and abs(float(f[3])) < 2.0 and abs(float(f[4])) < 2.0 and f[5] == "None"
    plan = json.loads((tmp_path / "plans" / "plan.json").read_text())
    assert plan["missions"]["hold_s"] == 60
    assert not math.isnan(plan["coverage"]["fraction_inside"])
