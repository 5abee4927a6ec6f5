"""What MCAP recording costs an upload (target: less than 10 % slower).

Part 1, always: for the frames of an upload (pymavlink-encoded MISSION_ITEM_INT /
MISSION_REQUEST_INT / HEARTBEAT), the cost of ``Recorder.frame`` in the calling thread, the cost
of encoding and writing a frame (done by the recorder's writer thread), of a flush (chunk
closed, written, fsynced), the time from a mission_ack event to its flush by the writer thread
(the README promises <= 0.2 s), and of reading a log back, complete and truncated; medians
over repeats.

Part 2, when ``sitl.fleet`` is available: a fleet upload (with read-back verification) to N
mock vehicles sharing one loopback port and one link, with and without a Recorder as the sink,
in the same run, alternating which goes first; the vehicles run in a child process (as real
vehicles are elsewhere) and, the worst case, in this process, sharing its interpreter. Two times per run: the whole ``GroundStation.upload``
call (heartbeat wait, upload, read-back) and the mission protocol alone (first MISSION_COUNT
sent to last MISSION_ACK seen); medians, the median ratio of back-to-back pairs, the time the
link threads spent inside the recorder as a share of the protocol time, and the time to close
the log afterwards.

    python3 bench/bench_recording.py [--vehicles 10] [--repeats 15] [--frames 2000]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from missionplan.log.reader import read_log  # noqa: E402
from missionplan.log.writer import Recorder  # noqa: E402
from missionplan.types import Mission, NullSink, VehiclePose  # noqa: E402


def _frames():
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    veh = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for direction, mav, msg in (
            ("tx", gcs, gcs.mission_item_int_encode(1, 1, 3, 3, 16, 0, 1, 0.0, 0.0, 0.0, 0.0,
                                                    473977420, 85455940, 30.0, 0)),
            ("rx", veh, veh.mission_request_int_encode(255, 190, 3, 0)),
            ("rx", veh, veh.heartbeat_encode(2, 3, 0, 0, 4))):
        fields = msg.to_dict()
        fields.pop("mavpackettype", None)
        out.append((direction, bytes(msg.pack(mav)), msg.get_type(), fields))
    return out


def per_frame_cost(tmp: Path, n_frames: int, repeats: int) -> tuple[float, float, float]:
    """Medians: µs per frame in the caller (queueing), µs per frame to encode and write it
    (the drain, done by the writer thread), ms per flush of one new frame (chunk + fsync)."""
    frames = _frames()
    caller, drain, per_flush = [], [], []
    for r in range(repeats):
        with Recorder(tmp / f"frames-{r}.mcap", command_line=["bench"], flush_interval_s=None) as rec:
            t0 = time.perf_counter()
            for i in range(n_frames):
                d, raw, name, fields = frames[i % 3]
                rec.frame(d, 1, raw, name, fields, time.time_ns())
            caller.append((time.perf_counter() - t0) / n_frames * 1e6)
            t0 = time.perf_counter()
            rec.flush()
            drain.append((time.perf_counter() - t0) / n_frames * 1e6)
            for _ in range(20):
                d, raw, name, fields = frames[0]
                rec.frame(d, 1, raw, name, fields, time.time_ns())
                t0 = time.perf_counter()
                rec.flush()
                per_flush.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(caller), statistics.median(drain), statistics.median(per_flush)


def ack_to_disk_ms(tmp: Path, repeats: int) -> float:
    """Median ms from a mission_ack event to the end of the flush it causes (chunk written and
    fsynced by the writer thread; the periodic flush is an hour away)."""
    frames = _frames()
    out = []
    with Recorder(tmp / "ack.mcap", command_line=["bench"], flush_interval_s=3600.0) as rec:
        for _ in range(repeats):
            d, raw, name, fields = frames[1]
            rec.frame(d, 1, raw, name, fields, time.time_ns())
            before = rec.flushes
            t0 = time.perf_counter()
            rec.event("mission_ack", {"sysid": 1, "type": 0})
            while rec.flushes == before:
                time.sleep(0.0005)
            out.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(out)


def read_cost_ms(tmp: Path, n_frames: int, repeats: int) -> tuple[float, float]:
    """Median ms to read back a log of n_frames frames: complete, and cut to two thirds."""
    frames = _frames()
    path = tmp / "read.mcap"
    with Recorder(path, command_line=["bench"], flush_interval_s=None, fsync=False) as rec:
        for i in range(n_frames):
            d, raw, name, fields = frames[i % 3]
            rec.frame(d, 1, raw, name, fields, time.time_ns())
            if i % 500 == 499:
                rec.flush()
    cut = tmp / "read-cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    out = []
    for p in (path, cut):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            read_log(p)
            times.append((time.perf_counter() - t0) * 1e3)
        out.append(statistics.median(times))
    return out[0], out[1]


class Stopwatch(NullSink):
    """An EventSink in front of another (a Recorder, or nothing): it notes when the mission
    protocol starts (first MISSION_COUNT sent) and ends (last MISSION_ACK), and adds up the
    time spent inside the inner sink, from every thread."""

    def __init__(self, inner=None):
        self.inner = inner
        self.inside_s = 0.0
        self.first_count = None
        self.last_ack = None
        self._lock = threading.Lock()

    def frame(self, direction, sysid, raw, msg_name, fields, time_ns):
        now = time.perf_counter()
        if msg_name == "MISSION_COUNT" and direction == "tx" and self.first_count is None:
            self.first_count = now
        if msg_name == "MISSION_ACK":
            self.last_ack = now
        if self.inner is not None:
            self.inner.frame(direction, sysid, raw, msg_name, fields, time_ns)
            dt = time.perf_counter() - now
            with self._lock:
                self.inside_s += dt

    def event(self, topic, payload, time_ns=None):
        if self.inner is not None:
            t0 = time.perf_counter()
            self.inner.event(topic, payload, time_ns)
            dt = time.perf_counter() - t0
            with self._lock:
                self.inside_s += dt

    @property
    def protocol_s(self) -> float:
        return self.last_ack - self.first_count


def _missions(n: int) -> list[Mission]:
    """Deployment missions as the planner makes them (takeoff, waypoint, yaw, gimbal, loiter)."""
    from missionplan.vehicles.mission import build_mission

    out = []
    for k in range(n):
        pose = VehiclePose(name=f"uav{k + 1}", sysid=k + 1, sensor_kind="camera", cluster=k,
                           x_enu_m=0.0, y_enu_m=0.0, heading_enu_rad=0.0,
                           lat_deg=33.6405 + 0.0005 * k, lon_deg=-117.8443 + 0.0004 * k,
                           alt_m=30.0, yaw_deg=float(37 * k % 360), gimbal_pitch_deg=-40.0, cost=1.0)
        out.append(build_mission(pose, autopilot="ardupilot", home_lat_deg=33.6405,
                                 home_lon_deg=-117.8443, home_alt_m=10.0))
    return out


FLEET_CHILD = """
import sys
from sitl.fleet import MockFleet
with MockFleet(int(sys.argv[1]), shared_port=True, autopilot="ardupilot") as fleet:
    print(next(iter(fleet.connection_strings().values())), flush=True)
    sys.stdin.read()            # serve until the benchmark closes our stdin
"""


class _Fleet:
    """N mock vehicles on one loopback port: in a child process (as real vehicles are), or in
    this process (sharing the interpreter with the uploader and the recorder: the worst case)."""

    def __init__(self, n: int, where: str):
        self.n, self.where = n, where

    def __enter__(self) -> str:
        if self.where == "process":
            root = str(Path(__file__).resolve().parents[1])
            self.proc = subprocess.Popen([sys.executable, "-c", FLEET_CHILD, str(self.n)], cwd=root,
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                         env=dict(os.environ, PYTHONPATH=root))
            return self.proc.stdout.readline().strip()
        from sitl.fleet import MockFleet

        self.fleet = MockFleet(self.n, shared_port=True, autopilot="ardupilot").start()
        return next(iter(self.fleet.connection_strings().values()))

    def __exit__(self, *exc) -> None:
        if self.where == "process":
            self.proc.stdin.close()
            self.proc.wait(timeout=30)
        else:
            self.fleet.stop()


def fleet_upload(tmp: Path, n_vehicles: int, repeats: int, where: str):
    """Alternating runs without and with recording; wall and protocol times per mode."""
    from missionplan.operations import GroundStation

    missions = _missions(n_vehicles)
    wall = {"without": [], "with": []}
    protocol = {"without": [], "with": []}
    inside_share, frames_per_upload, close_s = [], [], []
    for r in range(repeats):
        order = ("without", "with") if r % 2 == 0 else ("with", "without")
        for mode in order:
            # one UDP port for the whole fleet and one link: every frame of every vehicle goes
            # through the same link thread, the recorder's worst case
            with _Fleet(n_vehicles, where) as conn:
                rec = Recorder(tmp / f"fleet-{where}-{r}.mcap", command_line=["bench"]) \
                    if mode == "with" else None
                watch = Stopwatch(rec)
                t0 = time.perf_counter()
                with GroundStation(conn, recorder=watch) as station:
                    results = station.upload(missions)
                dt = time.perf_counter() - t0
                if rec is not None:
                    t1 = time.perf_counter()
                    rec.close()
                    close_s.append(time.perf_counter() - t1)
                    inside_share.append(watch.inside_s / watch.protocol_s)
                    frames_per_upload.append(len(read_log(rec.path).frames()))
                bad = [x for x in results if not (x.ok and x.verified)]
                if bad:
                    raise SystemExit(f"upload failed in the benchmark: {bad[0].error}")
                wall[mode].append(dt)
                protocol[mode].append(watch.protocol_s)
    return wall, protocol, inside_share, frames_per_upload, close_s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--frames", type=int, default=2000)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-recording-") as d:
        tmp = Path(d)
        us_caller, us_drain, ms_flush = per_frame_cost(tmp, args.frames, args.repeats)
        ms_ack = ack_to_disk_ms(tmp, args.repeats)
        ms_read, ms_read_cut = read_cost_ms(tmp, 10 * args.frames, args.repeats)
        print(f"Part 1: recorder cost ({args.frames} frames, median of {args.repeats} runs)")
        print(f"| {'measure':<50} | {'median':>10} |")
        print(f"|{'-' * 52}|{'-' * 12}|")
        print(f"| {'Recorder.frame in the calling (link) thread':<50} | {us_caller:>7.1f} µs |")
        print(f"| {'encode + write one frame (writer thread)':<50} | {us_drain:>7.1f} µs |")
        print(f"| {'flush after one new frame (chunk + fsync)':<50} | {ms_flush:>7.3f} ms |")
        print(f"| {'mission_ack event to on disk (writer thread)':<50} | {ms_ack:>7.1f} ms |")
        print(f"| {f'read_log, {10 * args.frames} frames, complete':<50} | {ms_read:>7.1f} ms |")
        print(f"| {f'read_log, {10 * args.frames} frames, cut to 2/3 (recovery)':<50} | "
              f"{ms_read_cut:>7.1f} ms |")
        try:
            import sitl.fleet  # noqa: F401
        except ImportError as exc:
            print(f"\nPart 2 skipped: {exc}; no mock vehicles to upload to.")
            return 0
        print(f"\nPart 2: fleet upload with read-back verification, {args.vehicles} mock vehicles "
              f"(ArduPilot profile) on one loopback port, one link; {args.repeats} runs per mode, "
              "alternating")
        print(f"| {'vehicles run in':<16} | {'measure':<30} | {'without s':>9} | {'with s':>9} | "
              f"{'ratio':>6} | {'overhead':>8} |")
        print(f"|{'-' * 18}|{'-' * 32}|{'-' * 11}|{'-' * 11}|{'-' * 8}|{'-' * 10}|")
        notes = []
        for where, label in (("process", "another process"), ("inprocess", "this process")):
            wall, protocol, share, frames, close_s = fleet_upload(tmp, args.vehicles, args.repeats, where)
            for what, data in (("whole upload call", wall), ("protocol, 1st COUNT..last ACK", protocol)):
                a, b = statistics.median(data["without"]), statistics.median(data["with"])
                # runs r without and with are back to back: the median of the pairs' ratios is
                # robust to the machine's load drifting during the benchmark
                ratio = statistics.median(y / x for x, y in zip(data["without"], data["with"]))
                print(f"| {label:<16} | {what:<30} | {a:>9.3f} | {b:>9.3f} | {ratio:>6.3f} | "
                      f"{100 * (ratio - 1):>+7.1f}% |")
            notes.append(f"{label}: {statistics.median(frames):.0f} frames per fleet upload; the link "
                         f"threads spent a median {100 * statistics.median(share):.1f} % of the "
                         "protocol time inside the recorder; closing the log after the upload took "
                         f"{1e3 * statistics.median(close_s):.1f} ms")
        for n in notes:
            print(n)
        print("times: medians; ratio: median of the back-to-back pairs' ratios (with/without). "
              "Target: recording slows an upload by less than 10 %.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
