"""Seeded faults, malformed input and fleets of simulated vehicles."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from sitl.errors import SimConfigError as InputError, SimLinkError as LinkError
from sitl.faults import MISSION_MESSAGES, FaultConfig, FaultInjector
from sitl.fleet import MockFleet
from sitl.mock_vehicle import MockVehicle

pytestmark = pytest.mark.timeout(90)

REPO = Path(__file__).resolve().parents[2]


def decisions(cfg: FaultConfig, salt: str = "sysid1") -> list:
    inj = FaultInjector(cfg, salt=salt)
    out = []
    for i in range(200):
        out.append(inj.plan("rx", "MISSION_ITEM_INT"))
        out.append(inj.plan("tx", "MISSION_REQUEST"))
        if i % 3 == 0:
            inj.plan("tx", "HEARTBEAT")                  # interleaving must not matter
        out.append(inj.nack_item(i))
    return out


def test_fault_decisions_are_deterministic_for_a_seed():
    cfg = dict(drop_rx=0.2, drop_tx=0.2, duplicate=0.1, reorder=0.1, delay_s=(0.0, 0.05),
               nack_item_prob=0.05)
    for seed in (0, 7, 12345):
        a = decisions(FaultConfig(seed=seed, **cfg))
        b = decisions(FaultConfig(seed=seed, **cfg))
        assert a == b, f"seed {seed}: decisions differ between runs"
    assert decisions(FaultConfig(seed=1, **cfg)) != decisions(FaultConfig(seed=2, **cfg))
    assert decisions(FaultConfig(seed=1, **cfg), "sysid1") != \
        decisions(FaultConfig(seed=1, **cfg), "sysid2")
    # heartbeat draws do not shift the mission streams
    inj = FaultInjector(FaultConfig(seed=5, **cfg), "x")
    ref = [inj.plan("rx", "MISSION_ITEM_INT") for _ in range(50)]
    inj2 = FaultInjector(FaultConfig(seed=5, **cfg), "x")
    got = []
    for _ in range(50):
        inj2.plan("rx", "HEARTBEAT")
        got.append(inj2.plan("rx", "MISSION_ITEM_INT"))
    assert got == ref


def test_fault_rates_match_the_config():
    inj = FaultInjector(FaultConfig(seed=11, drop_rx=0.3, duplicate=0.2), "s")
    plans = [inj.plan("rx", "MISSION_ITEM_INT") for _ in range(4000)]
    dropped = sum(1 for p in plans if len(p) == 0) / len(plans)
    duplicated = sum(1 for p in plans if len(p) == 2) / len(plans)
    assert abs(dropped - 0.3) < 0.03, f"seed 11: drop rate {dropped:.3f}"
    assert abs(duplicated - 0.7 * 0.2) < 0.03, f"seed 11: duplicate rate {duplicated:.3f}"
    only = FaultInjector(FaultConfig(seed=11, drop_rx=1.0, only_msgs=MISSION_MESSAGES), "s")
    assert only.plan("rx", "HEARTBEAT") == (0.0,) and only.plan("rx", "MISSION_COUNT") == ()


@pytest.mark.parametrize("bad", [dict(drop_rx=1.5), dict(delay_s=(0.2, 0.1)),
                                 dict(duplicate=-0.1), dict(delay_s="x")])
def test_fault_config_rejects_nonsense(bad):
    with pytest.raises(InputError):
        FaultConfig(seed=1, **bad)


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
@pytest.mark.parametrize("seed", [1, 2])
def test_lossy_upload_still_stores_exactly_the_mission(autopilot, seed, gcs_factory, helpers):
    items = helpers.deployment_mission(autopilot)
    cfg = FaultConfig(seed=seed, drop_rx=0.2, drop_tx=0.2, duplicate=0.1, reorder=0.1,
                      delay_s=(0.0, 0.02), only_msgs=MISSION_MESSAGES)
    with MockVehicle(1, autopilot=autopilot, faults=cfg) as v:
        g = gcs_factory(v.address)
        res = None
        for attempt in range(6):
            res = g.upload(items, timeout_s=8.0)
            if res["ack"] == M.MAV_MISSION_ACCEPTED:
                break
            time.sleep(0.3)
        assert res["ack"] == M.MAV_MISSION_ACCEPTED, f"seed {seed}: {res}"
        assert v.mission == items, f"seed {seed}: stored mission differs"
        s = v.stats
        assert s["faults_dropped_rx"] + s["faults_dropped_tx"] > 0, f"seed {seed}: no faults hit"


def _malformed_datagrams(seed: int, dangerous: list[bytes], harmless: list[bytes],
                         n: int) -> list[bytes]:
    """Random bytes, and frames that would change the mission, truncated or corrupted."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        kind = i % 5
        if kind == 0:                                     # random bytes
            out.append(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
        elif kind == 1:                                   # random bytes behind a v2 marker
            body = rng.integers(0, 256, int(rng.integers(1, 280)), dtype=np.uint8).tobytes()
            out.append(b"\xfd" + body)
        elif kind == 2:                                   # truncated frame
            f = dangerous[int(rng.integers(len(dangerous)))]
            out.append(f[: int(rng.integers(1, len(f)))])
        elif kind == 3:                                   # one corrupted byte: bad CRC
            f = bytearray(dangerous[int(rng.integers(len(dangerous)))])
            j = int(rng.integers(1, len(f)))
            f[j] ^= int(rng.integers(1, 256))
            out.append(bytes(f))
        else:                                             # a whole harmless frame + junk
            f = harmless[int(rng.integers(len(harmless)))]
            out.append(f + rng.integers(0, 256, int(rng.integers(1, 40)),
                                        dtype=np.uint8).tobytes())
    return out


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_garbage_does_not_crash_or_change_the_mission(autopilot, gcs_factory, helpers):
    seed = 2024
    items = helpers.deployment_mission(autopilot)
    with MockVehicle(1, autopilot=autopilot) as v:
        g = gcs_factory(v.address)
        assert g.upload(items)["ack"] == M.MAV_MISSION_ACCEPTED
        mav = g.mav
        # frames that would change the mission if one got through whole
        dangerous = [bytes(m.pack(mav)) for m in (
            mav.mission_clear_all_encode(1, 1, 0),
            mav.mission_count_encode(1, 1, 0, 0),
            mav.mission_count_encode(1, 1, 3, 0),
            mav.mission_item_int_encode(1, 1, 0, 3, 16, 0, 1, 0, 0, 0, 0, 1, 2, 3.0, 0),
            mav.mission_write_partial_list_encode(1, 1, 0, 0, 0))]
        harmless = [bytes(m.pack(mav)) for m in (
            mav.heartbeat_encode(6, 8, 0, 0, 0), mav.mission_request_list_encode(1, 1, 0),
            mav.mission_request_int_encode(1, 1, 0, 0))]
        for i, d in enumerate(_malformed_datagrams(seed, dangerous, harmless, 1000)):
            g.send_raw(d)
            if i % 20 == 19:
                time.sleep(0.002)          # stay within the socket's receive buffer
        # whole frames for another sysid: ignored
        g.send(mav.mission_clear_all_encode(9, 1, 0))
        g.send(mav.mission_count_encode(9, 1, 0, 0))
        time.sleep(0.5)
        down = g.download()
        assert down is not None, f"seed {seed}: vehicle stopped answering"
        s = v.stats
        assert s["handler_errors"] == 0, v.last_error
        assert s["datagrams_rx"] >= 1000, f"seed {seed}: datagrams lost before the vehicle"
        assert s["bad_frames"] >= 600, f"seed {seed}: {s}"
        assert s["ignored_other_sysid"] == 2
        assert v.mission == items, f"seed {seed}: the stored mission changed"
        assert s["uploads_completed"] == 1 and s["items_received"] == len(items)
        assert len(down) == len(items)


def test_shared_port_fleet_routes_by_sysid(gcs_factory, helpers):
    profiles = ["ardupilot", "px4", "px4"]
    with MockFleet(3, shared_port=True, base_sysid=5, autopilot=profiles) as fleet:
        conns = fleet.connection_strings()
        assert sorted(conns) == [5, 6, 7] and len(set(conns.values())) == 1
        addr = fleet.vehicles[0].address
        g = gcs_factory(addr)
        g.send(g.mav.heartbeat_encode(6, 8, 0, 0, 0))
        missions = {}
        for v, prof in zip(fleet.vehicles, profiles):
            missions[v.sysid] = helpers.deployment_mission(prof, yaw_deg=10.0 * v.sysid)
            assert g.upload(missions[v.sysid], target=v.sysid)["ack"] == M.MAV_MISSION_ACCEPTED
        for v in fleet.vehicles:
            assert v.mission == missions[v.sysid]
        heard = {m.get_srcSystem() for m in g.drain(1.2) + g.received
                 if m.get_type() == "HEARTBEAT"}
        assert heard == {5, 6, 7}
        autopilots = {m.get_srcSystem(): m.autopilot for m in g.received
                      if m.get_type() == "HEARTBEAT"}
        assert autopilots == {5: M.MAV_AUTOPILOT_ARDUPILOTMEGA, 6: M.MAV_AUTOPILOT_PX4,
                              7: M.MAV_AUTOPILOT_PX4}
        # clearing one leaves the others alone; a sysid outside the fleet is ignored
        assert g.clear(target=6) == M.MAV_MISSION_ACCEPTED
        g.send(g.mav.mission_clear_all_encode(42, 1, 0))
        time.sleep(0.2)
        assert fleet.vehicle(6).mission == []
        assert fleet.vehicle(5).mission == missions[5] and fleet.vehicle(7).mission == missions[7]
        assert fleet.vehicle(5).stats["ignored_other_sysid"] >= 1


def test_fleet_one_port_each_and_signing(gcs_factory, helpers):
    key = b"k" * 32
    with MockFleet(2, shared_port=False, autopilot="px4", signing_key=key) as fleet:
        conns = fleet.connection_strings()
        assert len(set(conns.values())) == 2
        for v in fleet.vehicles:
            g = gcs_factory(v.address, signing_key=key)
            items = helpers.deployment_mission("px4", yaw_deg=float(v.sysid))
            assert g.upload(items, target=v.sysid)["ack"] == M.MAV_MISSION_ACCEPTED
            assert v.mission == items


def test_fleet_rejects_bad_arguments():
    with pytest.raises(InputError):
        MockFleet(0)
    with pytest.raises(InputError):
        MockFleet(2, autopilot=["px4"])
    with pytest.raises(InputError):
        MockFleet(2, autopilot="inav")
    with pytest.raises(InputError):
        MockVehicle(1, signing_key=b"short")
    with MockVehicle(1) as v:
        with pytest.raises(LinkError, match="cannot bind UDP"):
            MockVehicle(2, bind=v.address).start()


def test_run_forever_prints_one_line_per_vehicle_and_stops(gcs_factory):
    import io

    fleet = MockFleet(3, autopilot=["px4", "ardupilot", "px4"])
    out, stop = io.StringIO(), threading.Event()
    t = threading.Thread(target=fleet.run_forever, kwargs=dict(out=out, stop_event=stop))
    t.start()
    time.sleep(0.5)
    port = fleet.vehicles[0].address[1]
    g = gcs_factory(("127.0.0.1", port))
    g.send(g.mav.mission_request_list_encode(2, 1, 0))
    assert g.wait("MISSION_COUNT", 2.0) is not None
    stop.set()
    t.join(5)
    assert not t.is_alive()
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("sysid   1  px4") and f"udpout:127.0.0.1:{port}" in lines[0]
    assert "ardupilot" in lines[1] and lines[-1] == "simulated fleet stopped"


def test_sim_main_runs_until_ctrl_c():
    code = "from sitl.fleet import main; raise SystemExit(main(2, 0, 'px4', None, 1.0))"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)
    lines = []
    try:
        deadline = time.monotonic() + 20
        while len(lines) < 3 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line.rstrip("\n"))
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert lines[0].startswith("sysid   1  px4") and "udpout:127.0.0.1:" in lines[0]
    assert lines[1].startswith("sysid   2  px4")
    assert "stopped" in rest


@pytest.mark.slow
def test_sim_main_puts_the_fleet_at_a_given_home_with_a_plans_sysids(tmp_path):
    """``missionplan sim`` backend: home (lat, lon) and sysids reach every vehicle, seen over UDP."""
    import socket
    import threading

    from pymavlink.dialects.v20 import ardupilotmega as mav2

    from sitl import fleet as fleet_mod

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    started = []
    real_run = fleet_mod.MockFleet.run_forever

    def run_briefly(self, out=None, stop_event=None):
        started.append(self)
        ev = threading.Event()
        threading.Timer(3.0, ev.set).start()
        real_run(self, out=open(tmp_path / "out.txt", "w"), stop_event=ev)

    fleet_mod.MockFleet.run_forever = run_briefly
    try:
        t = threading.Thread(target=fleet_mod.main, args=(2, port, "ardupilot", None, 40.0),
                             kwargs=dict(home=(47.3977, 8.5456), home_alt_m=488.0, sysids=[7, 9],
                                         autopilots=["ardupilot", "px4"]))
        t.start()
        for _ in range(100):
            if started:
                break
            time.sleep(0.02)
        g = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        g.settimeout(0.2)
        mav = mav2.MAVLink(None, 255, 190)
        g.sendto(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav), ("127.0.0.1", port))
        seen = {}
        end = time.monotonic() + 2.5
        while time.monotonic() < end and len(seen) < 2:
            try:
                data, _ = g.recvfrom(65535)
            except socket.timeout:
                continue
            for m in mav2.MAVLink(None, 0, 0).parse_buffer(data) or []:
                if m.get_type() == "GLOBAL_POSITION_INT" and m.lat != 0:
                    seen[m.get_srcSystem()] = (m.lat * 1e-7, m.lon * 1e-7, m.alt / 1000.0)
        g.close()
        t.join(timeout=5)
    finally:
        fleet_mod.MockFleet.run_forever = real_run
    assert sorted(seen) == [7, 9]
    for lat, lon, alt in seen.values():
        assert abs(lat - 47.3977) < 1e-6 and abs(lon - 8.5456) < 1e-6 and abs(alt - 488.0) < 0.01
    assert [v.autopilot for v in started[0].vehicles] == ["ardupilot", "px4"]


def test_sim_main_bad_values_are_one_line_and_exit_2(capsys):
    from sitl.fleet import main
    import io
    err = io.StringIO()
    assert main(2, 0, "ardupilot", None, 1.0, home=(95.0, 0.0), err=err) == 2
    assert err.getvalue().strip() == "missionplan: error: --home: (95.0, 0.0) is not a latitude/longitude in degrees"
    err = io.StringIO()
    assert main(2, 0, "ardupilot", None, 1.0, sysids=[3, 3], err=err) == 2
    assert "2 distinct sysids needed" in err.getvalue() and err.getvalue().count("\n") == 1
