"""What a new operator hits at the command line: every argument checked before the work, logs
that never replace inputs, one silent vehicle failing alone, flags in either place."""

import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from missionplan.cli import main
from missionplan.demo import bundled_targets_path
from sitl.fleet import MockFleet
from sitl.mock_vehicle import MockVehicle

REPO = Path(__file__).resolve().parents[2]
DEMO = str(bundled_targets_path())


def run_cli(*args, cwd, timeout=300):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "missionplan.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, env=env, timeout=timeout)


@pytest.fixture(scope="module")
def plan_json(demo_plan_dir):
    """The shared demo plan's plan.json (read only)."""
    return demo_plan_dir / "plan.json"


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_log_never_replaces_an_input_and_nothing_is_planned(tmp_path, capsys):
    geo = tmp_path / "geo.csv"
    assert main(["demo-targets", "--out", str(geo)]) == 0
    before = geo.read_bytes()
    capsys.readouterr()
    code = main(["plan", "--targets", str(geo), "--log", str(geo), "--out", str(tmp_path / "p")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "--log" in err and "geo.csv" in err
    assert geo.read_bytes() == before and not (tmp_path / "p").exists()


def test_log_never_replaces_the_plan_it_uploads(plan_json, tmp_path, capsys):
    before = plan_json.read_bytes()
    code = main(["upload", str(plan_json), "--connect", "udpout:127.0.0.1:9", "--log", str(plan_json)])
    err = capsys.readouterr().err
    assert code == 2 and "--log" in err and plan_json.read_bytes() == before
    other = tmp_path / "notes.txt"
    other.write_text("my notes\n")
    code = main(["fly", str(plan_json), "--sim", "--log", str(other)])
    assert code == 2 and other.read_text() == "my notes\n"


def test_bad_upload_connection_is_refused_before_planning(tmp_path, capsys):
    code = main(["plan", "--targets", DEMO, "--out", str(tmp_path / "p"), "--no-log", "--upload", "foo:bar"])
    err = capsys.readouterr().err
    assert code == 2 and "--upload" in err and err.count("\n") == 1
    assert not (tmp_path / "p").exists()


@pytest.mark.parametrize("argv", [
    ["plan", "--targets", DEMO, "--out", "/proc/plans", "--no-log"],
    ["demo-targets", "--out", "/proc/x.csv"],
    ["download", "--connect", "udpout:127.0.0.1:9", "--out", "/proc/x.wp"],
])
def test_unwritable_outputs_are_usage_errors(argv, capsys):
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("missionplan: error: --out") and "internal error" not in err


def test_plan_out_below_a_file_is_a_usage_error(tmp_path, capsys):
    f = tmp_path / "somefile"
    f.write_text("x")
    assert main(["plan", "--targets", DEMO, "--out", str(f / "sub"), "--no-log"]) == 2
    assert "--out" in capsys.readouterr().err


def test_same_vehicle_connected_twice_is_refused(plan_json, capsys):
    code = main(["upload", str(plan_json), "--no-log", "--connect", "uav1=udpout:127.0.0.1:9",
                 "--connect", "uav1=udpout:127.0.0.1:10"])
    err = capsys.readouterr().err
    assert code == 2 and "already has a connection" in err and "uav1" in err


def test_debug_and_verbose_after_the_command(tmp_path, capsys):
    assert main(["plan", "--targets", DEMO, "--out", str(tmp_path / "p"), "--no-log", "--no-picture", "-v", "--debug"]) == 0
    with pytest.raises(Exception):
        # --debug after the command shows the traceback instead of the one line
        main(["upload", str(tmp_path / "missing.json"), "--connect", "udpout:127.0.0.1:9", "--debug"])


def test_exit_codes_are_in_help(tmp_path):
    r = run_cli("--help", cwd=tmp_path)
    assert r.returncode == 0 and "exit codes:" in r.stdout and "130" in r.stdout
    assert "a log never replaces an input" in r.stdout
    r = run_cli("fly", "--help", cwd=tmp_path)
    assert "exit codes:" in r.stdout and "--ready-timeout-s" in r.stdout


def test_one_silent_vehicle_fails_alone_when_autopilots_are_detected(plan_json, capsys):
    """Default fleet, no --autopilot: profiles come from each HEARTBEAT, all at once; the silent
    vehicle fails after its own timeout and the others are uploaded and verified."""
    vs = [MockVehicle(s, autopilot="px4").start() for s in (1, 2, 3)]
    try:
        conns = [f"uav{v.sysid}={v.connection_string}" for v in vs]
        conns.append(f"uav4=udpout:127.0.0.1:{_free_udp_port()}")
        argv = ["upload", str(plan_json), "--no-log", "--heartbeat-timeout-s", "1.5"]
        for c in conns:
            argv += ["--connect", c]
        code = main(argv)
    finally:
        for v in vs:
            v.stop()
    out, err = capsys.readouterr()
    assert code == 4
    assert sum(re.search(r"ok, \d+ items", line) is not None and "verified" in line
               for line in out.splitlines()) == 3, out
    assert "uav4 sysid 4: FAILED" in out and "no heartbeat from sysid 4" in out
    assert "upload failed for 1 of 4 vehicle(s): uav4" in err


def test_udpin_detection_is_concurrent_and_a_silent_vehicle_fails_alone(plan_json, capsys):
    port = _free_udp_port()
    fleet = MockFleet(3, autopilot="ardupilot", gcs=("127.0.0.1", port)).start()
    try:
        code = main(["upload", str(plan_json), "--no-log", "--heartbeat-timeout-s", "1.5",
                     "--connect", f"udpin:127.0.0.1:{port}"])
    finally:
        fleet.stop()
    out, err = capsys.readouterr()
    assert code == 4
    assert sum(re.search(r"ok, \d+ items", line) is not None for line in out.splitlines()) == 3, out
    assert "no heartbeat from sysid 4" in out


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_ctrl_c_during_upload_says_what_each_vehicle_was_left_with(plan_json, tmp_path):
    import signal

    from sitl.faults import FaultConfig

    slow = FaultConfig(seed=1, delay_s=(0.4, 0.4))
    vs = [MockVehicle(1, autopilot="ardupilot").start()] + \
         [MockVehicle(s, autopilot="ardupilot", faults=slow).start() for s in (2, 3, 4)]
    try:
        argv = [sys.executable, "-m", "missionplan.cli", "-v", "upload", str(plan_json), "--no-log",
                "--autopilot", "ardupilot"]
        for v in vs:
            argv += ["--connect", f"uav{v.sysid}={v.connection_string}"]
        p = subprocess.Popen(argv, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=dict(os.environ, PYTHONPATH=str(REPO)))
        seen = []
        for line in p.stdout:          # interrupt once the slow ones have items on the vehicle
            seen.append(line)
            if "sysid 3: uploading 2/" in line:
                break
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        for v in vs:
            v.stop()
    out = "".join(seen) + out
    assert p.returncode == 130, out + err
    assert re.search(r"uav1 sysid 1: ok, \d+ items", out) and "verified" in out
    assert "may now be partial" in out
    assert "1 of 4 vehicle(s) uploaded and verified before the interrupt" in out
    assert "missionplan: warning: uav3 sysid 3: its mission may be partial" in err and "error: warning" not in err
    assert "Traceback" not in err


def test_an_upload_log_holds_the_plans_map_channels(plan_json, tmp_path, capsys):
    from missionplan.log.reader import read_log

    vs = [MockVehicle(s, autopilot="ardupilot").start() for s in (1, 2, 3, 4)]
    log = tmp_path / "upload.mcap"
    try:
        argv = ["upload", str(plan_json), "--log", str(log)]
        for v in vs:
            argv += ["--connect", f"uav{v.sysid}={v.connection_string}"]
        assert main(argv) == 0, capsys.readouterr()
    finally:
        for v in vs:
            v.stop()
    rec = read_log(log)
    import json

    geo = json.loads(rec.messages["/plan/geo"][-1].data["geojson"])     # foxglove.GeoJSON
    kinds = {f["properties"]["kind"] for f in geo["features"]}
    assert {"footprint", "vehicle", "cluster_center"} <= kinds
    poses = rec.messages["/plan/poses"]
    assert len(poses) == 4 and {p.data["frame_id"] for p in poses} == {f"vehicle/{s}" for s in (1, 2, 3, 4)}


def test_sim_vehicles_with_a_plan_runs_the_first_n_of_its_vehicles(plan_json, tmp_path):
    import signal

    p = subprocess.Popen([sys.executable, "-m", "missionplan.cli", "sim", "--vehicles", "3", "--plan",
                          str(plan_json), "--port", "0"], cwd=tmp_path, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
    lines = []
    try:
        for line in p.stdout:
            lines.append(line)
            if "simulated fleet running" in line:
                break
    finally:
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
    running = [ln for ln in lines if ln.startswith("sysid")]
    assert [ln.split()[1] for ln in running] == ["1", "2", "3"], "".join(lines) + err
    assert lines[0].startswith(f"the first 3 of the 4 vehicles of {plan_json} (uav1, uav2, uav3)")


def test_sim_more_vehicles_than_the_plan_has_is_refused(plan_json, tmp_path):
    r = run_cli("sim", "--vehicles", "5", "--plan", plan_json, "--port", "0", cwd=tmp_path, timeout=60)
    assert r.returncode == 2 and r.stdout == "" and r.stderr.count("\n") == 1, r.stdout + r.stderr
    assert r.stderr.startswith(f"missionplan: error: sim --plan {plan_json}: --vehicles 5, but the plan has 4 vehicles")


def test_an_interrupted_upload_warns_as_a_warning_not_an_error(capsys):
    from missionplan import cliflight
    from missionplan.types import UploadResult
    from missionplan.vehicles.upload import UploadInterrupted

    exc = UploadInterrupted([UploadResult("uav1", 1, True, 6, 0, 0.4, True),
                             UploadResult("uav2", 2, False, 6, 0, 0.4, False, "interrupted after 3 of 6 "
                                          "items: the mission on the vehicle may now be partial")])
    assert cliflight.interrupted_upload(exc) == 130
    out, err = capsys.readouterr()
    assert "1 of 2 vehicle(s) uploaded and verified before the interrupt" in out
    assert err.splitlines() == ["missionplan: warning: uav2 sysid 2: its mission may be partial: upload it "
                                "again before flying", "missionplan: error: interrupted"]


def test_a_vehicle_silent_in_the_heartbeat_wait_reports_the_time_it_was_waited_for(plan_json, capsys):
    import re

    code = main(["upload", str(plan_json), "--no-log", "--heartbeat-timeout-s", "1",
                 "--connect", f"udpout:127.0.0.1:{_free_udp_port()}"])
    out = capsys.readouterr().out
    failed = [ln for ln in out.splitlines() if ": FAILED, " in ln]
    assert code == 4 and len(failed) == 4, out
    for line in failed:               # waited out the 1 s timeout, not "0.00 s"
        assert float(re.search(r"retries, ([0-9.]+) s: no heartbeat", line).group(1)) >= 1.0, line
