"""Junk and forged datagrams thrown at the uploader's udpin link while it uploads: nothing
crashes, and no vehicle reported ok holds anything but the plan."""

from __future__ import annotations

import random
import socket
import threading
import time

import pytest

from missionplan import operations as ops
from missionplan.vehicles.link import mavlink
from missionplan.vehicles.mission import build_mission
from missionplan.vehicles.readback import compare_readback
from missionplan.types import VehiclePose
from missionplan.vehicles.upload import TransferSettings
from sitl import mock_vehicle as mock

pytestmark = pytest.mark.timeout(120)


class _Null:
    def write(self, b):
        pass


def _junk(seed: int, n: int, sysids: list[int]) -> list[bytes]:
    rng = random.Random(seed)
    forgers = {s: mavlink.MAVLink(_Null(), srcSystem=s, srcComponent=1) for s in sysids}
    out = []
    for i in range(n):
        mav = forgers[rng.choice(sysids)]
        k = i % 5
        if k == 0:
            out.append(rng.randbytes(rng.randint(0, 200)))
        elif k == 1:
            f = mav.mission_request_int_encode(255, 190, rng.randint(0, 9), 0).pack(mav)
            out.append(f[:rng.randint(1, len(f) - 1)])
        elif k == 2:
            out.append(mav.mission_ack_encode(255, 190, rng.choice([0, 1, 13]), 0).pack(mav))
        elif k == 3:
            out.append(mav.mission_count_encode(255, 190, rng.randint(0, 9), 0).pack(mav))
        else:
            out.append(mav.mission_item_int_encode(
                255, 190, rng.randint(0, 6), 3, 16, 0, 1, 0.0, 0.0, 0.0, 0.0,
                rng.randint(-10**8, 10**8), rng.randint(-10**8, 10**8), 50.0, 0).pack(mav))
    return out


@pytest.mark.parametrize("signed", [False, True])
def test_junk_and_forged_frames_never_make_a_corrupted_upload_succeed(signed):
    seed = 4242
    key = bytes(range(32)) if signed else None
    missions = []
    for s, ap in ((1, "ardupilot"), (2, "px4")):
        pose = VehiclePose(f"uav{s}", s, "camera", 0, 0.0, 0.0, 0.0, 47.3977, 8.5455 + s * 1e-4,
                           30.0, 90.0 * s, -45.0, 1.0)
        missions.append(build_mission(pose, autopilot=ap, home_lat_deg=47.397,
                                      home_lon_deg=8.545))
    conn = "udpin:127.0.0.1:0"
    gs = ops.GroundStation(conn, options=ops.LinkOptions(
        signing_key=key, transfer=TransferSettings(timeout_s=0.5, item_timeout_s=0.1)))
    link = gs.pool.get(conn)                  # the station's one link, kept open across uploads
    addr = link.local_address
    vehicles = {m.sysid: mock.MockVehicle(m.sysid, autopilot=m.autopilot, gcs=addr,
                                          signing_key=key).start() for m in missions}
    junk = _junk(seed, 250, sorted(vehicles))

    def spray():
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for d in junk:
            s.sendto(d, addr)
            time.sleep(0.002)
        s.close()

    sprayer = threading.Thread(target=spray)
    results = []
    try:
        link.wait_heartbeat(1, 10)
        sprayer.start()
        while sprayer.is_alive() or not results:
            rnd = gs.upload(missions)
            for r, m in zip(rnd, missions):
                if r.ok:
                    diff = compare_readback(m.items, vehicles[m.sysid].mission, m.autopilot)
                    assert diff is None, f"seed {seed}: sysid {m.sysid} reported ok but {diff}"
            results += rnd
    finally:
        sprayer.join()
        gs.close()
        for v in vehicles.values():
            v.stop()
    assert link.stats["rejected"] > 0, f"seed {seed}"
    if signed:
        # Unsigned forgeries cannot even be seen: every upload goes through.
        assert all(r.ok for r in results), [r.error for r in results if not r.ok]
    else:
        assert any(r.ok for r in results), f"seed {seed}: {[r.error for r in results]}"
