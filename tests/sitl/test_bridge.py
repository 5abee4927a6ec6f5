"""The SITL bridge: instance plans and process lifecycle, with stand-in binaries (the real
ArduCopter SITL runs in tests/conformance)."""

import os
import stat
from pathlib import Path

import pytest

from sitl.bridge import (ARDUPILOT_MOUNT_PARAMS, ARDUPILOT_NO_GPS_PARAMS, PX4_MOUNT_PARAMS, PX4_SITL_PARAMS,
                         PX4_NO_GPS_PARAMS, PX4_STREAMS_HZ, SitlError, find_binary, launch_sitl,
                         plan_instances, start_fleet)

REPO = Path(__file__).resolve().parents[2]


def fake_binary(tmp_path, body):
    p = tmp_path / "fake-sitl"
    p.write_text("#!/bin/sh\n" + body + "\n")
    p.chmod(p.stat().st_mode | stat.S_IEXEC)
    return str(p)


def test_ardupilot_instances(tmp_path):
    exe = fake_binary(tmp_path, "exit 0")
    inst = plan_instances("ardupilot", exe, [3, 7], home_lat_deg=33.659, home_lon_deg=-117.8495,
                          home_alt_m=12.5, speedup=10, root=tmp_path / "run",
                          instance_params={7: ARDUPILOT_NO_GPS_PARAMS})
    assert [i.connection_string for i in inst] == ["tcp:127.0.0.1:5760", "tcp:127.0.0.1:5770"]
    assert [i.sysid for i in inst] == [3, 7]
    argv = inst[1].argv
    assert argv[argv.index("--instance") + 1] == "1"
    assert argv[argv.index("--sysid") + 1] == "7"
    assert argv[argv.index("--speedup") + 1] == "10"
    assert argv[argv.index("--home") + 1] == "33.6590000,-117.8495000,12.50,0"
    parms = [Path(argv[argv.index("--defaults") + 1].split(",")[-1]),
             Path(inst[0].argv[inst[0].argv.index("--defaults") + 1].split(",")[-1])]
    seven, three = (dict(line.split() for line in p.read_text().splitlines()) for p in parms)
    assert "SYSID_THISMAV" not in seven and "MAV_SYSID" not in seven      # --sysid does it
    for name, value in ARDUPILOT_MOUNT_PARAMS.items():
        assert float(three[name]) == value and float(seven[name]) == value
    assert seven["SIM_GPS1_ENABLE"] == "0" and "SIM_GPS1_ENABLE" not in three
    assert inst[0].workdir != inst[1].workdir
    assert inst[0].workdir.parent == tmp_path / "run"


def test_bad_arguments_are_usage_errors(tmp_path):
    exe = fake_binary(tmp_path, "exit 0")
    for kw, text in ((dict(speedup=0), "speedup must be positive"),
                     (dict(home_alt_m=float("nan")), "home altitude must be a finite"),
                     (dict(instance_params={9: {"X": 1}}), r"sysid\(s\) \[9\] not in the fleet"),
                     (dict(params={"BAD NAME": 1}), "not a parameter name")):
        with pytest.raises(SitlError, match=text) as e:
            plan_instances("ardupilot", exe, [1], home_lat_deg=1.0, home_lon_deg=2.0,
                           root=tmp_path / "r", **kw)
        assert e.value.exit_code == 2
    with pytest.raises(SitlError, match="sysids must be distinct"):
        plan_instances("ardupilot", exe, [1, 1], home_lat_deg=1.0, home_lon_deg=2.0, root=tmp_path)


def test_px4_instances_and_sysid_rule(tmp_path):
    exe = fake_binary(tmp_path, "exit 0")
    inst = plan_instances("px4", exe, [1, 2], home_lat_deg=1.0, home_lon_deg=2.0, root=tmp_path)
    assert [i.connection_string for i in inst] == ["udpin:127.0.0.1:14540", "udpin:127.0.0.1:14541"]
    assert inst[1].argv[1:3] == ["-i", "1"] and inst[0].env["PX4_HOME_LAT"] == "1.0000000"
    with pytest.raises(SitlError, match="sysid 1, the plan wants 5"):
        plan_instances("px4", exe, [5], home_lat_deg=1.0, home_lon_deg=2.0, root=tmp_path)


def test_px4_instances_get_their_parameters_gimbal_and_one_mavlink_link(tmp_path):
    exe = fake_binary(tmp_path, "exit 0")
    inst = plan_instances("px4", exe, [1, 2], home_lat_deg=1.0, home_lon_deg=2.0, root=tmp_path / "r",
                          speedup=5, params={"SDLOG_MODE": -1}, instance_params={2: PX4_NO_GPS_PARAMS})
    one, two = (i.env for i in inst)
    for name, value in PX4_MOUNT_PARAMS.items():                # gimbal manager: MAVLink v2 in, AUX out
        assert one[f"PX4_PARAM_{name}"] == two[f"PX4_PARAM_{name}"] == str(value)
    assert one["PX4_PARAM_SDLOG_MODE"] == "-1" and one["PX4_SIM_SPEED_FACTOR"] == "5"
    assert two["PX4_PARAM_SIM_GPS_USED"] == "0" and "PX4_PARAM_SIM_GPS_USED" not in one
    no_gimbal = plan_instances("px4", exe, [1], home_lat_deg=1.0, home_lon_deg=2.0, root=tmp_path / "g",
                               gimbal=False)[0].env
    assert not any(k.startswith("PX4_PARAM_MNT") for k in no_gimbal)
    # every instance, gimbal or not: no in-flight gyro calibration (it stalls PX4's HRT queue on arming)
    assert PX4_SITL_PARAMS == {"IMU_GYRO_CAL_EN": 0}
    for env in (one, two, no_gimbal):
        assert env["PX4_PARAM_IMU_GYRO_CAL_EN"] == "0"
    mine = plan_instances("px4", exe, [1], home_lat_deg=1.0, home_lon_deg=2.0, root=tmp_path / "c",
                          params={"IMU_GYRO_CAL_EN": 1})[0].env
    assert mine["PX4_PARAM_IMU_GYRO_CAL_EN"] == "1"                # the caller's parameters win
    # PX4's rcS sources px4-rc.mavlink from PATH: ours comes first, one link on 14540+i
    for i in inst:
        assert i.env["PATH"].split(os.pathsep)[0] == str(i.workdir)
        rc = (i.workdir / "px4-rc.mavlink").read_text()
        assert rc.count("mavlink start") == 1 and "-o $udp_offboard_port_remote" in rc
        assert "udp_offboard_port_remote=$((14540+px4_instance))" in rc
        streams = {line.split()[5]: float(line.split()[7]) for line in rc.splitlines()
                   if line.startswith("mavlink stream")}
        assert streams == PX4_STREAMS_HZ


def test_px4_runs_without_real_time_scheduling(tmp_path):
    """As root PX4 would give its threads SCHED_FIFO 99 and starve everything else."""
    exe = fake_binary(tmp_path, 'grep -E "Max realtime priority|^CapBnd" /proc/self/limits /proc/self/status; '
                                "exec sleep 60")
    fleet = start_fleet("px4", [1], binary=exe, home_lat_deg=0, home_lon_deg=0, settle_s=0.3,
                        root=tmp_path / "run")
    try:
        import time as _time
        _time.sleep(0.3)
        out = (fleet.log_dir(1) / "sitl.log").read_text()
    finally:
        fleet.stop()
    rtprio = [line for line in out.splitlines() if "Max realtime priority" in line][0].split()
    assert rtprio[-2:] == ["0", "0"] or rtprio[-3:-1] == ["0", "0"], out
    if os.geteuid() == 0:
        cap_bnd = int([line for line in out.splitlines() if "CapBnd" in line][0].split()[-1], 16)
        assert not cap_bnd & (1 << 23), f"CAP_SYS_NICE still in the bounding set: {out}"


def test_missing_binary_is_one_clear_line(monkeypatch, tmp_path):
    monkeypatch.delenv("MISSIONPLAN_ARDUPILOT_BIN", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(SitlError, match="no ardupilot SITL binary: give --sitl-bin PATH"):
        find_binary("ardupilot")
    with pytest.raises(SitlError, match="not an executable file"):
        find_binary("ardupilot", str(tmp_path / "nothing"))


def test_lifecycle_stops_by_pid(tmp_path):
    exe = fake_binary(tmp_path, "exec sleep 60")
    fleet = start_fleet("ardupilot", [1, 2], binary=exe, home_lat_deg=0, home_lon_deg=0, settle_s=0.2)
    pids = [s.pid for s in fleet.instances]
    assert all(s.alive() for s in fleet.instances) and len(set(pids)) == 2
    root = fleet.root
    fleet.stop()
    assert not any(s.alive() for s in fleet.instances)
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    assert not root.exists()


def test_instance_that_dies_is_reported_and_others_stopped(tmp_path):
    exe = fake_binary(tmp_path, 'if [ "$5" = "--instance" ] && [ "$6" = "1" ]; then echo "bad frame" ; exit 3; fi\nexec sleep 60')
    with pytest.raises(SitlError, match=r"instance 1 exited with code 3: bad frame \(logs in .*ardupilot-1\)") as e:
        start_fleet("ardupilot", [1, 2], binary=exe, home_lat_deg=0, home_lon_deg=0, settle_s=0.5,
                    root=tmp_path / "run")
    assert e.value.exit_code == 4
    assert (tmp_path / "run" / "ardupilot-1" / "sitl.log").read_text().strip() == "bad frame"
    assert not (tmp_path / "run" / "ardupilot-0").exists()      # the healthy one is cleaned up


class _Pose:
    def __init__(self, sysid):
        self.sysid = sysid


class _Origin:
    alt_m = 42.0


class _Deployment:
    home_lat_deg, home_lon_deg, origin = 33.6, -117.8, _Origin()
    poses = (_Pose(2), _Pose(5))


def test_launch_sitl_marks_failed_and_keeps_their_logs(tmp_path):
    exe = fake_binary(tmp_path, 'echo "$@"; exec sleep 60')
    lines = []
    handles, conns = launch_sitl(_Deployment(), kind="ardupilot", binary=exe, speedup=5,
                                 run_dir=tmp_path / "run", settle_s=0.2, progress=lines.append)
    assert conns == {2: "tcp:127.0.0.1:5760", 5: "tcp:127.0.0.1:5770"}
    (fleet,) = handles
    log = fleet.log_dir(5) / "sitl.log"
    argv = log.read_text().split()
    assert argv[argv.index("--home") + 1] == "33.6000000,-117.8000000,42.00,0"
    assert argv[argv.index("--speedup") + 1] == "5" and argv[argv.index("--sysid") + 1] == "5"
    fleet.mark_failed(5, "never became ready")
    kept = fleet.stop()
    assert kept == {5: tmp_path / "run" / "ardupilot-1"} and log.is_file()
    assert not (tmp_path / "run" / "ardupilot-0").exists()
    assert any("sysid 5) never became ready: its logs are kept in" in line for line in lines)


def test_a_run_folder_made_for_the_instances_goes_when_they_all_succeed(tmp_path):
    """``fly --sitl --log x.mcap`` runs the instances in ``x/``: no empty ``x/`` is left behind,
    and a folder that was there before stays with what the user had in it."""
    exe = fake_binary(tmp_path, "exec sleep 60")
    (fleet,), _ = launch_sitl(_Deployment(), kind="ardupilot", binary=exe, run_dir=tmp_path / "x",
                              settle_s=0.2, progress=None)
    assert (tmp_path / "x" / "ardupilot-0").is_dir()
    assert fleet.stop() == {} and not (tmp_path / "x").exists()
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    (fleet,), _ = launch_sitl(_Deployment(), kind="ardupilot", binary=exe, run_dir=mine, settle_s=0.2,
                              progress=None)
    fleet.stop()
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]


def test_launch_sitl_missing_binary_is_a_usage_error(tmp_path, monkeypatch):
    monkeypatch.delenv("MISSIONPLAN_ARDUPILOT_BIN", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(SitlError, match="no ardupilot SITL binary") as e:
        launch_sitl(_Deployment(), kind="ardupilot", binary=None, progress=None)
    assert e.value.exit_code == 2

