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
    doc = json.loads(plan_json.read_text())
    lat, lon = float(doc["home"]["lat_deg"]), float(doc["home"]["lon_deg"])
    pad = next(v for v in doc["transit"]["vehicles"] if v["name"] == "uav1")     # its home: its pad
    vs = [MockVehicle(s, autopilot="ardupilot", speedup=20.0, home_lat_deg=lat + 0.018,
                      home_lon_deg=lon).start() for s in (1, 2, 3, 4)]
    try:
        argv = ["fly", str(plan_json), "--no-log", "--ready-timeout-s", "60", "--watch-s", "0"]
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
    assert f"{lat + 0.018:.7f},{lon:.7f}" in err
    assert f"from the plan's home {pad['pad_lat_deg']:.7f},{pad['pad_lon_deg']:.7f}" in err
    assert "tolerance 50 m" in err and "not armed" in err


def _fly_and_interrupt(plan_json, tmp_path, *extra):
    log = tmp_path / "fly.mcap"
    argv = [sys.executable, "-m", "missionplan.cli", "-v", "fly", str(plan_json), "--sim", "--log", str(log),
            "--watch-s", "0", *extra]
    p = subprocess.Popen(argv, cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
    seen = []
    try:
        for line in p.stdout:          # interrupt once two vehicles fly their missions
            seen.append(line)
            if sum("mission started" in ln for ln in seen) >= 2:
                break
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=90)
    finally:
        if p.poll() is None:
            p.kill()
    return p.returncode, "".join(seen) + out, err, log


def _states(out):
    block = out.split("interrupted; the vehicles now:\n", 1)[1].splitlines()[:4]
    return {ln.split()[0]: ln for ln in block if ln.startswith("  uav")}


@pytest.mark.timeout(180)
def test_ctrl_c_during_fly_shows_every_vehicle_and_rtl_tells_those_armed_to_return(plan_json, tmp_path):
    from missionplan.log.reader import read_log

    code, out, err, log = _fly_and_interrupt(plan_json, tmp_path, "--on-interrupt", "rtl")
    assert code == 130, out + err
    states = _states(out)
    assert sorted(states) == ["uav1", "uav2", "uav3", "uav4"], out
    in_air = [name for name, ln in states.items() if "in the air" in ln]
    assert in_air and f"vehicle(s) in the air: " in err and all(n in err for n in in_air), err
    assert "told" in out and "to return to launch (RTL)" in out
    assert "missionplan: error: interrupted" in err and "Traceback" not in err
    rec = read_log(log)
    for name in in_air:
        sysid = int(name[3:])
        sent = [f for f in rec.frames(sysid, "tx") if f.msg_name == "COMMAND_LONG" and f.fields.get("command") == 20]
        assert sent, f"no RETURN_TO_LAUNCH sent to {name}"
        modes = [f.fields.get("custom_mode") for f in rec.frames(sysid, "rx") if f.msg_name == "HEARTBEAT"]
        assert 6 in modes, (name, modes[-5:])            # ArduCopter RTL, as the vehicle reported it


@pytest.mark.timeout(180)
def test_ctrl_c_during_fly_without_a_terminal_leaves_them_holding(plan_json, tmp_path):
    from missionplan.log.reader import read_log

    code, out, err, log = _fly_and_interrupt(plan_json, tmp_path)
    assert code == 130, out + err
    states = _states(out)
    assert len(states) == 4
    assert "left as they are" in err and "Traceback" not in err
    rec = read_log(log)
    assert not any(f.msg_name == "COMMAND_LONG" and f.fields.get("command") == 20 for f in rec.frames(direction="tx"))


@pytest.mark.timeout(180)
def test_replay_of_a_fly_log_cut_by_sigkill_shows_each_vehicles_last_state(plan_json, tmp_path):
    from missionplan import replay

    log = tmp_path / "fly.mcap"
    argv = [sys.executable, "-m", "missionplan.cli", "-v", "fly", str(plan_json), "--sim", "--log", str(log),
            "--watch-s", "0"]
    p = subprocess.Popen(argv, cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
    seen = []
    try:
        for line in p.stdout:
            seen.append(line)
            if sum("mission started" in ln for ln in seen) >= 2:
                break
        import time

        time.sleep(1.5)            # past the recorder's flush interval (1 s): the flight so far is on disk
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    text = replay.summary(log)
    flight = text.split("flight:\n", 1)[1].splitlines()
    cut_short = 0
    for n in (1, 2, 3, 4):           # each vehicle: its result if it had one by then, else its last state
        line = next((ln for ln in flight if f"uav{n}" in ln), None)
        assert line is not None, text
        if "holding pose" not in line:
            assert "no flight result recorded" in line and "last state" in line, line
            cut_short += 1
    assert cut_short >= 1, text      # two vehicles had only just started their missions
