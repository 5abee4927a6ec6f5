"""Serial links (telemetry radios, USB autopilots) against our simulated vehicles on a
pseudo-terminal pair: the vehicles on the master side, the ground station opens the slave."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from missionplan.cli import main
from missionplan.errors import InputError, LinkError
from missionplan.run import check_connection_string, parse_serial
from missionplan.vehicles.link import Link
from sitl.mock_vehicle import MockVehicle
from sitl.serial_endpoint import PtyEndpoint

pytestmark = pytest.mark.timeout(120)

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def pty_vehicles():
    """start(sysids, autopilot) -> a started PtyEndpoint serving those vehicles."""
    eps = []

    def start(sysids=(1,), autopilot="ardupilot"):
        ep = PtyEndpoint()
        for s in sysids:
            ep.add(MockVehicle(s, autopilot=autopilot))
        ep.start()
        eps.append(ep)
        return ep

    yield start
    for ep in eps:
        ep.stop()


@pytest.mark.parametrize("conn, want", [
    ("/dev/ttyUSB0", ("serial", "/dev/ttyUSB0", 57600)),
    ("/dev/ttyUSB0,115200", ("serial", "/dev/ttyUSB0", 115200)),
    ("serial:/dev/ttyUSB0:57600", ("serial", "/dev/ttyUSB0", 57600)),
    ("serial:/dev/ttyACM0", ("serial", "/dev/ttyACM0", 57600)),
    ("serial:/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0:921600",
     ("serial", "/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0", 921600)),
])
def test_the_three_serial_forms_and_the_default_baud(conn, want):
    assert parse_serial(conn) == want


@pytest.mark.parametrize("conn, words", [
    ("/dev/ttyUSB0,fast", "baud rate 'fast'"), ("serial:/dev/ttyUSB0:0", "baud rate '0'"),
    ("serial:", "no serial device")])
def test_a_bad_baud_rate_or_no_device_is_a_usage_error(conn, words):
    with pytest.raises(InputError, match=words) as e:
        check_connection_string(conn)
    assert conn in str(e.value) and e.value.exit_code == 2


def test_a_missing_device_is_one_line_exit_2_before_any_work(tmp_path, capsys):
    code = main(["clear", "--connect", "/dev/ttyNOPE9"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert err.startswith("missionplan: error: --connect /dev/ttyNOPE9: no such serial device /dev/ttyNOPE9")
    notes = tmp_path / "notes.txt"
    notes.write_text("x")
    with pytest.raises(InputError, match="is not a serial device"):
        check_connection_string(str(notes))
    # the Python API opening the link itself: a link failure (exit 4), one line
    with pytest.raises(LinkError, match="no such serial device") as e:
        Link.open("serial:/dev/ttyNOPE9:57600")
    assert e.value.exit_code == 4 and "\n" not in str(e.value)


def test_a_device_that_is_no_tty_is_a_link_error_naming_it():
    with pytest.raises(LinkError, match="cannot open serial:/dev/null: /dev/null is not a serial port"):
        Link.open("serial:/dev/null")


@pytest.mark.parametrize("form", ["{}", "{},115200", "serial:{}:57600"])
def test_link_over_a_pty_hears_every_vehicle_at_the_given_baud(pty_vehicles, form):
    ep = pty_vehicles((1, 2), "px4")
    conn = form.format(ep.path)
    with Link.open(conn) as link:
        assert link.wait_heartbeat(1, 5.0) == "px4" and link.wait_heartbeat(2, 5.0) == "px4"
        assert link.local_address == (ep.path, 115200 if ",115200" in conn else 57600)
    assert ep.stats["bad_frames"] == 0


def test_the_pty_vehicle_reassembles_a_frame_split_over_writes(pty_vehicles):
    """A serial line is a stream: a frame written in two pieces is still one frame."""
    from missionplan.vehicles.link import mavlink

    ep = pty_vehicles((3,))
    with Link.open(ep.path) as link:
        link.wait_heartbeat(3, 5.0)
        mav = mavlink.MAVLink(None, 255, 190)
        frame = bytes(mav.mission_request_list_encode(3, 1, 0).pack(mav))
        link.send_raw(frame[:5])
        link.recv(0.2)
        link.send_raw(frame[5:])
        got = []
        for _ in range(50):
            got += [f for f in link.recv(0.1) if f.msg_name == "MISSION_COUNT"]
            if got:
                break
    assert got and got[0].sysid == 3
    assert ep.stats["bad_frames"] == 0


def test_cli_upload_over_a_pty_uploads_and_verifies(pty_vehicles, demo_plan_dir, tmp_path):
    """``missionplan upload plan.json --connect /dev/pts/N``: four vehicles behind one radio."""
    ep = pty_vehicles((1, 2, 3, 4), "ardupilot")
    r = subprocess.run([sys.executable, "-m", "missionplan.cli", "upload", str(demo_plan_dir / "plan.json"),
                        "--connect", ep.path, "--autopilot", "ardupilot", "--no-log"], cwd=tmp_path,
                       capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(REPO)), timeout=100)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = [ln for ln in r.stdout.splitlines() if "verified" in ln]
    counts = {v.sysid: len(v.mission) for v in ep.vehicles.values()}
    assert len(lines) == 4 and all(f": ok, {counts[int(ln.split('sysid ')[1].split(':')[0])]} items" in ln
                                   for ln in lines), r.stdout
    for v in ep.vehicles.values():
        assert v.stats["uploads_completed"] == 1 and len(v.mission) >= 6
