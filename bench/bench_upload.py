"""Mission upload: speed beside MAVSDK, reliability under loss, robustness to junk datagrams.

Three tables, all on loopback against ``sitl.mock_vehicle`` vehicles (one port each):

1. Fleet upload of 10 vehicles (5 ArduPilot, 5 PX4 profile), missions built by
   ``mission.build_mission`` from 10 seeded poses, the vehicles in this process and (a second
   table) in a process of their own: median wall time over repeats of
   - ours, cold: a new ``GroundStation`` (opens the links, waits for HEARTBEATs, uploads, reads back);
   - ours, warm: links already open and HEARTBEATs heard, upload without and with read-back;
   - MAVSDK (``mavsdk`` 4.x mission_raw, bundled libcmavsdk): warm (systems discovered,
     ``upload_mission_async`` to all at once) and cold (new instance, connect, discover,
     upload); ratios ours / MAVSDK. Same mocks (a fleet for each uploader: a simulated vehicle
     sends every frame to every ground station it has heard, so a shared fleet feeds each
     uploader the other's traffic -- ``--shared-fleet`` measures that), same missions, same
     run, order alternating.
   The simulated vehicles are Python: in this process they share the GIL with our uploader but
   not with MAVSDK's C++ threads, so there the table charges our uploader for the vehicles'
   time; in their own process (as a real vehicle is) both uploaders meet the same vehicles on
   equal terms. The vehicles' own CPU per upload is printed under each table.
2. Loss sweep 0/10/20/30 % dropped in both directions (seeded per vehicle), N uploads per
   rate in fleets of 10: success rate, median and worst per-vehicle time, and the number of
   uploads reported successful whose vehicle holds something else than the plan (checked on
   the mock's memory with ``compare_readback``) -- must be 0.
3. 1,000 random and malformed datagrams, plus forged frames carrying the vehicles' sysids,
   thrown at the uploader's udpin link during fleet uploads (unsigned and signed): no crash,
   no corrupted mission reported as success.

    python3 bench/bench_upload.py [--quick] [--repeats 5] [--uploads 50] [--seed 1]
                                  [--only speed|loss|junk] [--vehicles here|apart|both]
                                  [--shared-fleet]
"""

from __future__ import annotations

import argparse
import random
import socket
import statistics
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from missionplan.operations import GroundStation, LinkOptions  # noqa: E402
from missionplan.vehicles.link import mavlink  # noqa: E402
from missionplan.vehicles.mission import build_mission  # noqa: E402
from missionplan.vehicles.readback import compare_readback  # noqa: E402
from missionplan.types import VehiclePose  # noqa: E402
from sitl.faults import FaultConfig  # noqa: E402
from sitl.mock_vehicle import MockVehicle  # noqa: E402

N_VEHICLES = 10


def poses(seed: int, n: int = N_VEHICLES) -> list[VehiclePose]:
    rng = random.Random(seed)
    out = []
    for i in range(n):
        sysid = i + 1
        out.append(VehiclePose(
            name=f"uav{sysid}", sysid=sysid, sensor_kind="camera", cluster=i,
            x_enu_m=0.0, y_enu_m=0.0, heading_enu_rad=0.0,
            lat_deg=47.3977 + rng.uniform(-0.002, 0.002),
            lon_deg=8.5455 + rng.uniform(-0.002, 0.002),
            alt_m=rng.uniform(20.0, 60.0), yaw_deg=rng.uniform(0.0, 360.0),
            gimbal_pitch_deg=rng.uniform(-90.0, -10.0), cost=1.0,
            autopilot="ardupilot" if i % 2 == 0 else "px4"))
    return out


def missions_for(seed: int, n: int = N_VEHICLES):
    return [build_mission(p, autopilot=p.autopilot, home_lat_deg=47.3970,
                          home_lon_deg=8.5450) for p in poses(seed, n)]


def start_vehicles(missions, **kw) -> dict[int, MockVehicle]:
    return {m.sysid: MockVehicle(m.sysid, autopilot=m.autopilot, **kw).start() for m in missions}


def table(title: str, header: list[str], rows: list[list[str]]) -> None:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    print(f"\n{title}")
    print("| " + " | ".join(h.ljust(w) for h, w in zip(header, widths)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for r in rows:
        print("| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |")


# ---------------------------------------------------------------------- 1. speed


class MavsdkGcs:
    """MAVSDK as a ground station connected to every vehicle."""

    def __init__(self, conns: dict[int, str]):
        import mavsdk
        from mavsdk import ComponentType, Configuration, Mavsdk
        from mavsdk.plugins.mission_raw import MissionRaw

        mavsdk.log_subscribe(lambda level, msg, f, line: int(level) < 2)
        self.mavsdk = Mavsdk(Configuration.create_with_component_type(
            ComponentType.GROUND_STATION))
        for c in conns.values():
            result = self.mavsdk.add_any_connection(c.replace("udpout:", "udpout://", 1))
            if int(result) != 0:
                raise RuntimeError(f"MAVSDK could not open {c}: {result!r}")
        deadline = time.monotonic() + 15
        systems = {}
        while len(systems) < len(conns) and time.monotonic() < deadline:
            for s in self.mavsdk.get_systems():
                if s.has_autopilot():
                    systems[s.get_system_id()] = s
            time.sleep(0.01)
        if len(systems) < len(conns):
            raise RuntimeError(f"MAVSDK discovered only {sorted(systems)}")
        self.raw = {sid: MissionRaw(s) for sid, s in systems.items()}

    def upload(self, missions) -> list[str]:
        from mavsdk.plugins.mission_raw import MissionItem as RawItem

        done = threading.Semaphore(0)
        results: dict[int, str] = {}

        def cb_for(sysid):
            def cb(result, _ud):
                results[sysid] = result.name
                done.release()
            return cb

        for m in missions:
            items = [RawItem(seq=i.seq, frame=i.frame, command=i.command, current=i.current,
                             autocontinue=i.autocontinue, param1=i.param1, param2=i.param2,
                             param3=i.param3, param4=i.param4, x=i.x, y=i.y, z=i.z,
                             mission_type=i.mission_type) for i in m.items]
            self.raw[m.sysid].upload_mission_async(items, cb_for(m.sysid))
        for _ in missions:
            if not done.acquire(timeout=30):
                break
        return [results.get(m.sysid, "NO_ANSWER") for m in missions]

    def close(self) -> None:
        self.mavsdk.destroy()


def warm_upload(station: GroundStation, missions, verify: bool) -> list:
    """An upload over the station's links, open already."""
    station.options = LinkOptions(verify=verify)
    return station.upload(missions)


def cold_upload(missions, conns) -> list:
    """An upload from scratch: open the links, wait for the HEARTBEATs, upload, read back."""
    with GroundStation(conns) as station:
        return station.upload(missions)


class VehiclesHere:
    """The simulated vehicles as threads of this process (they share its GIL with the uploader
    under test: MAVSDK's C++ threads do not, ours do)."""

    def __init__(self, seed: int):
        self.missions = missions_for(seed)
        self.vehicles = start_vehicles(self.missions)
        self.conns = {s: v.connection_string for s, v in self.vehicles.items()}

    def wrong(self) -> list[int]:
        return [m.sysid for m in self.missions
                if compare_readback(m.items, self.vehicles[m.sysid].mission, m.autopilot)]

    def cpu_s(self) -> float:
        return sum(_thread_cpu_s(t.native_id) for t in threading.enumerate()
                   if t.name.startswith("mock-vehicle"))

    def close(self) -> None:
        for v in self.vehicles.values():
            v.stop()


class VehiclesApart:
    """The same vehicles in a process of their own (as real vehicles are): ``--serve SEED``."""

    def __init__(self, seed: int):
        import json
        import subprocess

        self.proc = subprocess.Popen([sys.executable, __file__, "--serve", str(seed)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.conns = {int(k): v for k, v in json.loads(self.proc.stdout.readline()).items()}

    def _ask(self, what: str):
        import json

        self.proc.stdin.write(what + "\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def wrong(self) -> list[int]:
        return self._ask("wrong")

    def cpu_s(self) -> float:
        return float(self._ask("cpu"))

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=30)


def _thread_cpu_s(tid: int) -> float:
    try:
        with open(f"/proc/self/task/{tid}/schedstat") as f:
            return int(f.read().split()[0]) / 1e9
    except OSError:
        return 0.0


def serve(seed: int) -> int:
    """The vehicles of ``VehiclesApart``: connection strings on stdout, then answer 'wrong' (the
    vehicles not holding their mission) and 'cpu' (their threads' CPU seconds) until stdin ends."""
    import json

    here = VehiclesHere(seed)
    print(json.dumps(here.conns), flush=True)
    try:
        for line in sys.stdin:
            answer = here.wrong() if line.strip() == "wrong" else here.cpu_s()
            print(json.dumps(answer), flush=True)
    finally:
        here.close()
    return 0


def bench_speed(seed: int, repeats: int, where: str = "here", shared: bool = False) -> None:
    """The speed table, the vehicles in this process (``here``) or in their own (``apart``).

    Each uploader has a fleet of its own (the same vehicles, missions and placement) unless
    ``shared``: a simulated vehicle sends every frame to every ground station it has heard, so on
    one shared fleet each upload also fills the other uploader's sockets. MAVSDK's receive
    threads take that traffic as it comes, in the background on the other core, while ours
    (which reads its links during an operation) finds it queued at the start of its next timed
    upload."""
    make = VehiclesHere if where == "here" else VehiclesApart
    ours_fleet = make(seed)
    fleet = ours_fleet
    mavsdk_fleet = ours_fleet if shared else make(seed)
    missions = missions_for(seed)
    conns = ours_fleet.conns
    times: dict[str, list[float]] = {k: [] for k in
                                     ("cold", "warm_noverify", "warm_verify", "mavsdk_warm",
                                      "mavsdk_cold")}
    vcpu: dict[str, list[float]] = {"ours": [], "mavsdk": []}
    failures: list[str] = []
    try:
        station = GroundStation(conns, vehicles=missions)
        assert all(isinstance(ap, str) for ap in station.detect_autopilots().values())
        gcs = MavsdkGcs(mavsdk_fleet.conns)
        for r in range(repeats):
            order = ["ours", "mavsdk"] if r % 2 == 0 else ["mavsdk", "ours"]
            for who in order:
                fleet = ours_fleet if who == "ours" else mavsdk_fleet
                c0 = fleet.cpu_s()
                if who == "ours":
                    t0 = time.perf_counter()
                    res = warm_upload(station, missions, verify=False)
                    times["warm_noverify"].append(time.perf_counter() - t0)
                    vcpu["ours"].append(fleet.cpu_s() - c0)
                    t0 = time.perf_counter()
                    res += warm_upload(station, missions, verify=True)
                    times["warm_verify"].append(time.perf_counter() - t0)
                    failures += [x.error for x in res if not x.ok]
                else:
                    t0 = time.perf_counter()
                    res = gcs.upload(missions)
                    times["mavsdk_warm"].append(time.perf_counter() - t0)
                    vcpu["mavsdk"].append(fleet.cpu_s() - c0)
                    failures += [f"MAVSDK {x}" for x in res if x != "SUCCESS"]
        gcs.close()
        station.close()
        for r in range(repeats):
            order = ["ours", "mavsdk"] if r % 2 == 0 else ["mavsdk", "ours"]
            for who in order:
                t0 = time.perf_counter()
                if who == "ours":
                    res = cold_upload(missions, conns)
                    times["cold"].append(time.perf_counter() - t0)
                    failures += [x.error for x in res if not x.ok]
                else:
                    g = MavsdkGcs(mavsdk_fleet.conns)
                    res = g.upload(missions)
                    times["mavsdk_cold"].append(time.perf_counter() - t0)
                    g.close()
                    failures += [f"MAVSDK {x}" for x in res if x != "SUCCESS"]
        wrong = sorted(set(ours_fleet.wrong()) | set(mavsdk_fleet.wrong()))
    finally:
        ours_fleet.close()
        if mavsdk_fleet is not ours_fleet:
            mavsdk_fleet.close()
    med = {k: statistics.median(v) for k, v in times.items()}
    n_items = sum(len(m.items) for m in missions)
    rows = [
        ["ours, warm, no read-back", f"{med['warm_noverify'] * 1e3:.1f}",
         f"{med['warm_noverify'] / med['mavsdk_warm']:.2f}"],
        ["ours, warm, with read-back", f"{med['warm_verify'] * 1e3:.1f}",
         f"{med['warm_verify'] / med['mavsdk_warm']:.2f}"],
        ["MAVSDK mission_raw, warm", f"{med['mavsdk_warm'] * 1e3:.1f}", "1.00"],
        ["ours, cold (a new GroundStation)", f"{med['cold'] * 1e3:.1f}",
         f"{med['cold'] / med['mavsdk_cold']:.2f}"],
        ["MAVSDK, cold (connect + discover)", f"{med['mavsdk_cold'] * 1e3:.1f}", "1.00"],
    ]
    place = ("vehicles in this process (sharing its GIL with our uploader, not with MAVSDK's C++)"
             if where == "here" else "vehicles in a process of their own")
    place += ", one fleet shared by both uploaders" if shared else ", a fleet for each uploader"
    table(f"Fleet upload, {len(missions)} vehicles, {n_items} items, median of {repeats} "
          f"(seed {seed}), {place}", ["uploader", "median ms", "ratio to MAVSDK"], rows)
    print(f"failures: {len(failures)} {failures[:3]}; vehicles not holding the plan at the "
          f"end: {wrong}; the vehicles' CPU per warm upload without read-back: ours "
          f"{statistics.median(vcpu['ours']) * 1e3:.1f} ms, MAVSDK's "
          f"{statistics.median(vcpu['mavsdk']) * 1e3:.1f} ms")


# ---------------------------------------------------------------------- 2. loss sweep


def bench_loss(seed: int, uploads: int, rates: list[float]) -> None:
    rows = []
    for rate in rates:
        ok = 0
        elapsed: list[float] = []
        bad_success = 0
        errors: list[str] = []
        rounds = max(1, uploads // N_VEHICLES)
        for rnd in range(rounds):
            base = seed * 100_000 + int(rate * 100) * 1000 + rnd * N_VEHICLES
            missions = missions_for(base)
            vehicles = {m.sysid: MockVehicle(
                m.sysid, autopilot=m.autopilot,
                faults=FaultConfig(seed=base + m.sysid, drop_rx=rate, drop_tx=rate)).start()
                for m in missions}
            try:
                results = cold_upload(missions, {s: v.connection_string for s, v in vehicles.items()})
            finally:
                for v in vehicles.values():
                    v.stop()
            for m, r in zip(missions, results):
                elapsed.append(r.elapsed_s)
                if r.ok:
                    ok += 1
                    diff = compare_readback(m.items, vehicles[m.sysid].mission, m.autopilot)
                    if diff is not None:
                        bad_success += 1
                        errors.append(f"seed {base + m.sysid}: reported ok but {diff}")
                else:
                    errors.append(f"seed {base + m.sysid}: {r.error}")
        n = rounds * N_VEHICLES
        rows.append([f"{rate * 100:.0f} %", f"{n}", f"{ok / n * 100:.1f} %",
                     f"{statistics.median(elapsed):.2f}", f"{max(elapsed):.2f}",
                     f"{bad_success}"])
        for e in errors[:3]:
            print(f"  loss {rate:.0%}: {e}")
    table(f"Loss sweep, both directions, fleets of {N_VEHICLES} (seed {seed})",
          ["loss", "uploads", "success", "median s", "worst s", "ok but vehicle differs"], rows)


# ---------------------------------------------------------------------- 3. junk datagrams


def junk_datagrams(rng: random.Random, n: int, sysids: list[int]) -> list[bytes]:
    """Random bytes, broken frames, and well-formed frames forged with the vehicles' sysids."""
    class _Null:
        def write(self, b):
            pass

    forgers = {s: mavlink.MAVLink(_Null(), srcSystem=s, srcComponent=1) for s in sysids}
    out = []
    for i in range(n):
        kind = i % 6
        s = rng.choice(sysids)
        mav = forgers[s]
        if kind == 0:
            out.append(rng.randbytes(rng.randint(0, 300)))
        elif kind == 1:                 # a real frame, cut short
            f = mav.mission_request_int_encode(255, 190, rng.randint(0, 20), 0).pack(mav)
            out.append(f[:rng.randint(1, len(f) - 1)])
        elif kind == 2:                 # a real frame with one byte flipped
            f = bytearray(mav.mission_ack_encode(255, 190, 0, 0).pack(mav))
            f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
            out.append(bytes(f))
        elif kind == 3:                 # forged ACCEPTED / NACK from the vehicle's sysid
            out.append(mav.mission_ack_encode(255, 190, rng.choice([0, 0, 1, 4, 13, 14]),
                                              0).pack(mav))
        elif kind == 4:                 # forged request for any seq
            out.append(mav.mission_request_encode(255, 190, rng.randint(0, 30), 0).pack(mav))
        else:                           # forged item / count as if downloading
            if rng.random() < 0.5:
                out.append(mav.mission_count_encode(255, 190, rng.randint(0, 9), 0).pack(mav))
            else:
                out.append(mav.mission_item_int_encode(
                    255, 190, rng.randint(0, 8), 3, 16, 0, 1, 0.0, 0.0, 0.0, 0.0,
                    rng.randint(-900_000_000, 900_000_000), rng.randint(-10**9, 10**9),
                    rng.uniform(0, 500), 0).pack(mav))
    return out


def bench_junk(seed: int, n_datagrams: int) -> None:
    rows = []
    for signed in (False, True):
        key = bytes(range(32)) if signed else None
        rng = random.Random(seed)
        missions = missions_for(seed + 7, 4)
        station = GroundStation("udpin:127.0.0.1:0", options=LinkOptions(signing_key=key))
        link = station.pool.get("udpin:127.0.0.1:0")
        host, port = link.local_address
        vehicles = {m.sysid: MockVehicle(m.sysid, autopilot=m.autopilot, gcs=(host, port),
                                         signing_key=key).start() for m in missions}
        junk = junk_datagrams(rng, n_datagrams, sorted(vehicles))
        crashed = None
        stop = threading.Event()

        def spray():
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            for d in junk:
                if stop.is_set():
                    break
                s.sendto(d, (host, port))
                time.sleep(0.002)
            s.close()

        sprayer = threading.Thread(target=spray)
        results = []
        corrupted = 0
        by_sysid = {m.sysid: m for m in missions}
        t0 = time.perf_counter()
        try:
            link.wait_heartbeat(missions[0].sysid, 10)
            sprayer.start()
            while sprayer.is_alive():
                round_results = station.upload(missions)
                results += round_results
                # Right after each round: every vehicle reported ok holds exactly the plan.
                corrupted += sum(1 for r in round_results if r.ok and compare_readback(
                    by_sysid[r.sysid].items, vehicles[r.sysid].mission,
                    by_sysid[r.sysid].autopilot) is not None)
        except Exception as exc:  # noqa: BLE001 - the figure is whether anything escapes
            crashed = f"{type(exc).__name__}: {exc}"
        finally:
            stop.set()
            sprayer.join()
            wall = time.perf_counter() - t0
            rejected = link.stats["rejected"]
            station.close()
            for v in vehicles.values():
                v.stop()
        ok = [r for r in results if r.ok]
        rows.append(["signed" if signed else "unsigned", f"{len(junk)}", f"{rejected}",
                     f"{len(results)}", f"{len(ok)}", f"{corrupted}",
                     crashed or "no", f"{wall:.1f}"])
    table(f"Junk and forged datagrams at the uploader's udpin link during uploads of "
          f"{len(missions)} vehicles (seed {seed})",
          ["link", "datagrams", "frames rejected", "uploads", "ok", "ok but corrupted",
           "crash", "wall s"], rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and uploads")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--uploads", type=int, default=None, help="uploads per loss rate")
    ap.add_argument("--datagrams", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--only", choices=["speed", "loss", "junk"], default=None)
    ap.add_argument("--vehicles", choices=["here", "apart", "both"], default="both",
                    help="speed table: the simulated vehicles in this process, in their own, or "
                         "one table each (default)")
    ap.add_argument("--shared-fleet", action="store_true",
                    help="speed table: both uploaders on one fleet (each then also receives the "
                         "other's traffic)")
    ap.add_argument("--serve", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.serve is not None:
        return serve(a.serve)
    repeats = a.repeats or (3 if a.quick else 7)
    uploads = a.uploads or (10 if a.quick else 50)
    datagrams = 300 if a.quick and a.datagrams == 1000 else a.datagrams
    if a.only in (None, "speed"):
        for where in (["here", "apart"] if a.vehicles == "both" else [a.vehicles]):
            bench_speed(a.seed, repeats, where, shared=a.shared_fleet)
    if a.only in (None, "loss"):
        bench_loss(a.seed, uploads, [0.0, 0.1, 0.2, 0.3])
    if a.only in (None, "junk"):
        bench_junk(a.seed, datagrams)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
