"""The ground side at swarm size: `missionplan sim` past 254 vehicles spreads them over several
links (one port each, sysids 1..254 on each), and one upload verifies every mission over them."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "bench"))

from bench_swarm_upload import _free_base_port, swarm  # noqa: E402
from missionplan import operations as ops  # noqa: E402


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_300_vehicles_on_two_links_receive_and_verify_their_missions():
    dep, n_links = swarm(300)
    assert n_links == 2 and len({(p.link, p.sysid) for p in dep.poses}) == 300
    base = _free_base_port(n_links)
    sim = subprocess.Popen([sys.executable, "-m", "missionplan.cli", "sim", "--vehicles", "300", "--port",
                            str(base)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           env=dict(os.environ, PYTHONPATH=str(REPO)))
    try:
        lines = []
        for line in sim.stdout:
            lines.append(line)
            if "simulated fleet running" in line:
                break
        assert lines[0].startswith(f"link 0: sysids 1..254 (ardupilot), connect udpout:127.0.0.1:{base}")
        assert lines[1].startswith(f"link 1: sysids 1..46 (ardupilot), connect udpout:127.0.0.1:{base + 1}")
        conns = ops.parse_connections([f"link0=udpout:127.0.0.1:{base}", f"link1=udpout:127.0.0.1:{base + 1}"],
                                      dep)
        rep = ops.upload(dep, conns, policy=ops.MissionPolicy(autopilot="ardupilot"))
        assert rep.ok, [r.error for r in rep.results if not r.ok][:3]
        assert all(r.verified for r in rep.results) and len(rep.results) == 300
        # the same sysid on both links holds two different missions: routed by link, not by sysid
        a = ops.download(f"udpout:127.0.0.1:{base}", 7).items
        b = ops.download(f"udpout:127.0.0.1:{base + 1}", 7).items
        assert a[2].x != b[2].x or a[2].y != b[2].y
    finally:
        sim.terminate()
        sim.wait(10)
